"""The Gough-Stewart hexapod (docs/design.md §2.1), one module per seam: ``params``
(dataclasses, TOML presets), ``spatial`` (rotations, rigid-body maths), ``kinematics`` (IK,
J, J̇ẋ, FK, the per-leg kinematics the true plant shares) and ``dynamics`` (platform terms,
the joint-space model). Import from the submodules; this package re-exports nothing.
"""
