"""The package's own exception types. Every message is one line naming the input and the problem."""


class TracegenError(Exception):
    """Base class of every error tracegen raises on purpose."""


class InputError(TracegenError, ValueError):
    """A user-supplied value (array, file, argument) is malformed: wrong shape, NaN, out of range."""


class ConfigError(TracegenError, ValueError):
    """A configuration is invalid: unknown preset, unknown key, wrong type."""


class BackendUnavailableError(TracegenError, ImportError):
    """An optional backend (package, model weights) is missing; the message says what to install or pass."""
