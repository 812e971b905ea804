"""The one exception type jmpc raises for bad user input."""


class JmpcError(ValueError):
    """Bad input (shape, NaN/inf, empty data, inverted bounds, unknown name, missing file).

    The message is one line that names the problem; the CLI prints it and exits with code 2.
    """
