"""The forward model of the lfcam camera: modulation fields ψ, CFA, sensing operator, noise.

This package is the single home of the physics. It imports nothing of the
application (capture, calibrate, recon, sim_device all import it).

Array conventions
-----------------
* A light field in file/user layout is ``[U, V, H, W, 3]`` (view row, view column,
  pixel row, pixel column, RGB).
* A modulation field ψ in file layout is ``[N, U, V, H, W, 3]``.
* Inside torch code we use channel-first layouts: a light field batch is
  ``[B, C, H, W]`` with ``C = U·V·3`` ordered (u, v, colour), ψ is ``[B, N, C, H, W]``,
  and a measurement (N shots) is ``[B, N, H, W]``. :mod:`optics.layout` converts.
"""
