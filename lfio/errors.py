"""The error root of lfcam, in the lowest layer so that every package can raise from it.

Every error that a user can cause or fix (a bad file, a bad option, a device that misbehaves, a
full disk) is an :class:`LfcamError`; the command line prints it as one line and exits 2. Other
exceptions are bugs and keep their traceback.

============================  ==============================================================
class                         raised for
============================  ==============================================================
:class:`LfcamError`           root; never raised itself
:class:`SchemaError`          a file's content or an option out of type or range (lfio.schema)
:class:`SessionError`         a session directory missing, incomplete, corrupt, inconsistent
:class:`CalibrationError`     a calibration file missing, corrupt, not matching a session
:class:`LightFieldError`      a light field file or folder that cannot be read as documented
:class:`StorageError`         a write that failed: disk full, file too large, no permission
============================  ==============================================================

The format errors also derive from ``ValueError``, so code that catches ``ValueError`` catches
them too. ``capture.devices.DeviceError`` (the device
errors), ``recon.models.ModelError`` and ``lfcam.errors.UserError`` derive from the root too.
"""
from __future__ import annotations

import errno
import os


class LfcamError(Exception):
    """Root of every lfcam error of the user's making: printed as one line by the command line."""


class SchemaError(LfcamError, ValueError):
    """A file's content or a command-line value of the wrong type, out of range or missing."""


class SessionError(LfcamError, ValueError):
    """A session directory that is missing, incomplete, corrupt or inconsistent."""


class CalibrationError(LfcamError, ValueError):
    """A calibration file that is missing, corrupt, or does not match a session."""


class LightFieldError(LfcamError, ValueError):
    """A light field file or folder that cannot be read as documented."""


class StorageError(LfcamError, OSError):
    """A write that failed for a reason outside lfcam: no space, file-size limit, no permission.

    ``errno`` is the operating system's code (``ENOSPC``, ``EFBIG``, ``EACCES``, …)."""

    def __str__(self) -> str:
        return str(self.strerror)


# OSError codes that are the user's environment, not a bug: turned into one-line messages
STORAGE_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EFBIG", "EDQUOT", "EACCES", "EPERM", "EROFS")
                           if hasattr(errno, n))


def storage_error(e: OSError, path: str | os.PathLike[str] | None = None) -> StorageError:
    """One-line :class:`StorageError` for an ``OSError`` of :data:`STORAGE_ERRNOS` (``path``: what was written)."""
    what = {errno.ENOSPC: "no space left on the device", errno.EFBIG: "file too large (file-size limit reached)",
            errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
            errno.EROFS: "read-only file system"}.get(e.errno or 0, os.strerror(e.errno or 0).lower())
    where = path if path is not None else (e.filename or "write")
    err = StorageError(e.errno, f"{where}: {what}")
    err.filename = str(where)
    return err
