"""Calibration: estimate ψ of this camera from dark, flat-field and point-source shots.

API summary
-----------
* ``calibrate.pipeline.calibrate(session_dir, model="auto"|"per-pixel"|"parametric", log=print)``
  → ``(lfio.calibration.Calibration, Summary)``; ψ is per second of exposure at camera gain 1
  (``meta.exposure = 1``), includes the sensor response, and comes with ``psi_std``.
* ``calibrate.frames.CalibrationSession(Session)`` — groups and checks a calibration session.
* ``calibrate.darkflat`` — ``master_dark``, ``hot_pixels``, ``flat_field`` (dead pixels), ``normalise``.
* ``calibrate.pointsource.load_points`` — clipped mean over repeats, noise model, light-source checks.
* ``calibrate.gains.solve_gains`` — LED gains by least squares from the flat field.
* ``calibrate.parametric`` — ``fit`` / ``render`` / ``ParametricModel`` (mask, γ, stage offsets, r(x)).
* ``calibrate.response`` — r(x) = PRNU × vignetting.
* ``calibrate.register`` — ``estimate_shift`` (cv2.phaseCorrelate + least squares), ``register_mosaic``.
* ``calibrate.select.held_out`` — the ``auto`` choice.
* ``calibrate.checks`` — ``repeatability``, ``check_session`` (``lfcam calibrate --check``).
* ``calibrate.report.write_report`` — ``calibration_report.png``.

Method and measured accuracy: docs/calibration.md. calibrate never imports recon.
"""
