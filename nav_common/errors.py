class SceneError(ValueError):
    """A scene could not be built or loaded; the message says what was wrong and how to fix it."""


class EpisodeError(ValueError):
    """An episode is invalid for its scene (start off the navigable area, goal on another island, ...)."""


class DatasetError(ValueError):
    """An episode dataset file is unreadable or not in habitat's schema; the message names the file and the problem."""


class SceneWarning(UserWarning):
    """A scene loaded, but something about it looks wrong (up axis, winding, stray parts); the message says what."""


class CheckpointError(ValueError):
    """A checkpoint file is missing, truncated, corrupt, or of another architecture/camera than expected."""


class EvalError(ValueError):
    """Bad evaluator input (unknown split, a dataset without that split, ...); the message says how to fix it."""
