"""User-facing errors: the CLI prints them as one line and exits non-zero, never a traceback."""


class RtbenchError(Exception):
    """A problem with the user's input or environment (bad file, unknown scene, no GPU, ...)."""

    exit_code = 2


class AgreementError(RtbenchError):
    """A backend disagrees with the reference beyond the thresholds."""

    exit_code = 1
