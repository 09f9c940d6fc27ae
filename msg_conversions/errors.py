"""The one exception type of msg_conversions."""


class ConversionError(ValueError):
    """A message does not match the layout a conversion expects; the text is one line for users."""
