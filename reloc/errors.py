"""Exceptions of the reloc package (model, training, evaluation, pipeline)."""


class RelocError(Exception):
    """Base class for errors a user can act on; the CLI prints them as one line."""


class CheckpointError(RelocError):
    """A checkpoint is missing, corrupt, or from an incompatible version or config."""


class GeneratorStateError(CheckpointError):
    """A checkpoint's generator states do not fit the generators the resumed run makes; ``name``: the generator."""

    def __init__(self, message: str, name: str):
        super().__init__(message)
        self.name = name


class MissingGeneratorError(GeneratorStateError):
    """A checkpoint holds no state for a generator the resumed run draws from."""


class InputError(RelocError):
    """An image, dataset or argument is unusable (wrong size, channels, empty, ...)."""


class TrainingDivergedError(RelocError):
    """Training met a non-finite loss or weights; the last good checkpoint is kept as it was."""


class RecordingWedgedError(RelocError):
    """A recording's file writer stopped responding (rerun's writer thread blocks on a failed write and never
    returns, so ``disconnect()`` and interpreter shutdown would hang). Its temporary file has been removed; the
    process must end without waiting for rerun's threads (the CLI does ``os._exit``)."""
