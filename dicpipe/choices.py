"""Choices that the command line shows besides the settings registry, each declared once.

The settings of ``correlate`` and ``simulate`` (their choices, defaults, ranges and help)
are declared in :mod:`dicpipe.settings`. This module holds the strain methods
(:mod:`dicpipe.strain`) and the displacement fields with their ``--param`` keys
(:mod:`dicpipe.simulate.fields`). It imports nothing, so that ``dicpipe --help``, every
command's ``--help`` and a usage error load no numerical library
(``tests/unit/test_startup.py``).
"""

# --------------------------------------------------------------------------------------
# strain (dicpipe.strain)

STRAIN_METHODS = ("differentiate", "smooth-differentiate", "gradients", "gradients-smoothed", "window")

# --------------------------------------------------------------------------------------
# simulate (dicpipe.simulate.fields): field name -> key -> "description, unit, default"
# (for --help and the README).

FIELD_KEYS: dict[str, dict[str, str]] = {
    "translation": {
        "u": "displacement along x, px, default 0",
        "v": "displacement along y (down), px, default 0",
    },
    "affine": {
        "exx": "uniform normal strain along x, 1, default 0",
        "eyy": "uniform normal strain along y, 1, default 0",
        "gxy": "uniform engineering shear strain, 1, default 0",
        "rotation": "finite rotation applied after the strain (+ turns +x towards +y), degrees, default 0",
        "x0": "x of the fixed centre, px, default the image centre (width-1)/2",
        "y0": "y of the fixed centre, px, default the image centre (height-1)/2",
    },
    "rotation": {
        "angle": "exact finite rotation (+ turns +x towards +y, clockwise on screen), degrees, default 1",
        "x0": "x of the centre, px, default (width-1)/2",
        "y0": "y of the centre, px, default (height-1)/2",
    },
    "sinusoid": {
        "amplitude": "amplitude of the moving component, px, default 0.5",
        "period": "wavelength along the wave vector, px, default width/5",
        "angle": "direction of the wave vector from +x towards +y, degrees, default 0",
        "component": "which displacement component moves: u or v, -, default v",
        "phase": "phase at (0, 0), degrees, default 0",
    },
    "expression": {
        "u": "formula for u(x, y) in px of x, y (px); + - * / **, pi, e, sin cos tan exp log sqrt ..., -, default 0",
        "v": "formula for v(x, y) in px of x, y (px), -, default 0",
    },
    "cantilever": {
        "P": "end load, N, default 4.8",
        "E": "Young's modulus, MPa (N/mm^2), default 69000",
        "I": "second moment of area of the section, mm^4, default 175",
        "nu": "Poisson's ratio, 1, default 0.334",
        "G": "shear modulus, MPa, default 26000",
        "c": "half depth of the beam (depth 2c), mm, default 25",
        "L": "length of the beam (loaded end x=0, fixed end x=L), mm, default 110",
        "x_left": "beam x at the image's left edge (x = -0.5 px), mm, default 0 (L if x_direction is -1)",
        "x_direction": "+1: beam x grows with image x; -1: it shrinks, 1, default 1",
        "px_per_mm": "image scale, px/mm, default width/L (the whole length spans the width)",
        "axis_row": "image row of the neutral axis (beam y = 0; beam y up = image y down), px, default (height-1)/2",
        "max_displacement": "largest magnitude of (u, v) over the reference pixel centres, px, default 0.01*width",
        "magnification": "displacement magnification (overrides max_displacement), 1, default from max_displacement",
    },
}
