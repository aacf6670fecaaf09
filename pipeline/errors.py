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


class CasesFailed(PipelineError):
    """A stage that went through every case, some of which failed: `failures` holds one line per failed case
    ("name: error"). The command line names each and exits 1, like a run with failed cases."""

    def __init__(self, stage: str, failures: list[str]):
        super().__init__(f"{stage}: " + "; ".join(f"case {line}" for line in failures))
        self.failures = failures
