"""Names of the inversion models, frame conventions and LTM storage formats (no heavy imports,
so a command line can offer them as choices without loading the physics)."""

MODELS = ("full", "linear", "intensity", "known-angle")
FRAMES = ("exact", "thesis")
FORMATS = ("dense", "bsr")
#: Stokes components a camera measures per wall patch, by its polariser (camera.polariser)
MEASURED_COMPONENTS = {"linear": 3, "full": 4, "none": 1}
