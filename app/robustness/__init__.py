"""app.robustness: perturbations of the rig's window and the robustness benchmark (issue 7).

* :mod:`app.robustness.perturb` -- appearance changes applied to rendered
  windows (extra sensor noise, foreign-patch occlusion); the rest (gain,
  ambient, light tilt, empty table) are ``rig.RigConfig`` options;
* :mod:`app.robustness.bench` -- ``python -m app.robustness.bench``: out-of-range
  / wrong-object / empty-table detection rates against false alarms, and the
  appearance table (gain, noise, ambient, light direction, occlusion with and
  without the robust projection) on pcb and hole-slot.
"""
