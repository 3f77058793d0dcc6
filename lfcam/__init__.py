"""lfcam: a colour-coded-mask light field camera — capture, calibrate, reconstruct."""
__version__ = "0.1.0"
