"""File formats of lfcam: light fields, calibration files, sessions.

Each format is defined in one module here, used by its writer and all its readers.
"""
