"""The physics package's error types (a leaf module: every other module may raise them)."""


class SceneError(ValueError):
    """An invalid scene description; the message names the offending field."""
