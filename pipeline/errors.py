"""Domain exceptions. Each message says what was expected, what arrived and the likely fix."""


class PipelineError(Exception):
    """Base class for errors the command line reports without a traceback."""


class ConfigError(PipelineError):
    """A configuration file that cannot be turned into a valid run."""


class RunFolderError(PipelineError):
    """A run folder that cannot be created or would be overwritten."""


class RenderError(PipelineError):
    """A render that cannot be done as asked."""


class DetectError(PipelineError):
    """An image or run folder the detect stage cannot work on."""


class AdjustmentError(PipelineError):
    """An adjustment (orientation, similarity, accuracy model) given too few, degenerate or non-finite data."""
