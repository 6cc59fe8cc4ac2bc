"""The error every check raises: a configuration that cannot work, in one line."""


class ConfigError(ValueError):
    """A configuration that cannot work; the message names the key and the reason."""
