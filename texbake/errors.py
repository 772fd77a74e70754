"""The texbake error family and its exit codes.

Every failure a user can cause surfaces as one ``TexbakeError`` whose message is a
single line naming the file or field and what was expected.  The CLI prints it to
stderr and exits with its code; tracebacks only appear under ``--debug``.

Exit codes
----------
0  success (also "everything up to date")
1  a bake or a check failed
2  usage error (click's own code)
3  configuration error: an option, a spec field or a scene file is wrong
4  input/output error: a file is missing, unreadable, corrupt or not writable
"""

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_CONFIG = 3
EXIT_IO = 4


class TexbakeError(Exception):
    """Base class: a one-line, user-facing message plus an exit code."""

    exit_code = EXIT_FAILED

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class ConfigError(TexbakeError):
    """A spec field, CLI option or scene entry has a wrong value (exit 3)."""

    exit_code = EXIT_CONFIG


class InputError(TexbakeError):
    """An input file is missing, unreadable, corrupt or holds bad data (exit 4)."""

    exit_code = EXIT_IO


class OutputError(TexbakeError):
    """An output could not be written (exit 4)."""

    exit_code = EXIT_IO


class FormatError(InputError):
    """A KTX2 or EXR file breaks a structural rule of its container (exit 4)."""


class BakeError(TexbakeError):
    """A bake failed for a reason other than bad configuration or I/O (exit 1)."""

    exit_code = EXIT_FAILED


class CheckError(TexbakeError):
    """A preview check or validation failed (exit 1)."""

    exit_code = EXIT_FAILED


class PreviewUnavailableError(TexbakeError):
    """No headless OpenGL context could be created (exit 4)."""

    exit_code = EXIT_IO
