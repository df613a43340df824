"""Shared pieces of the tests' benchmark TOML files (imported as ``helpers``)."""

#: the 9-unknown scene of the sampler tests: tiny's geometry with a 3 x 3 monitor
TINY_3X3 = ('{ scene = "tiny", label = "tiny-3x3", monitor = { rows = 3, cols = 3, '
            'pixel_pitch = 0.08 }, camera = { patches = [8, 8] } }')


def grid_toml(scene: str = '"tiny"', model: str = "linear") -> str:
    """The [grid] table of a one-problem benchmark: ``scene`` (a TOML value), ``model``, the
    smiley image, black level 0, noise 1e-3, lam 1e-5, the exact cone, seed 0."""
    return (f'[grid]\nscenes = [{scene}]\nmodels = ["{model}"]\nimages = ["smiley"]\n'
            'black_levels = [0.0]\nnoise_levels = [0.001]\nlams = [1e-5]\n'
            'constraints = ["exact"]\nseeds = [0]\n')
