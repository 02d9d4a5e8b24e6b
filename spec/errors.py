"""The one error type every room raises for bad user input (a file, a field, a frame)."""


class InputError(ValueError):
    """Bad input; the message names the file, field or frame at fault and what is wrong with it.

    The command line prints it and exits with status 2; anything else is a bug and keeps its traceback.
    """
