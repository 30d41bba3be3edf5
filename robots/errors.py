"""The one base class of every error a user can cause (bad file, flag, model folder, data)."""


class InputError(ValueError):
    """A problem with the user's input: the CLI prints its message and exits 2."""
