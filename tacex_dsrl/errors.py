"""The one error type for bad user input (options, paths, saved files).

``tacex-dsrl`` prints a ``UserError`` as one sentence and exits with status 2;
any other exception is a bug and keeps its traceback. ``UserError`` subclasses
``ValueError``, so Python callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class UserError(ValueError):
    """Bad input from the user, said in one sentence naming the bad value and what is accepted."""


@contextlib.contextmanager
def user_input() -> Iterator[None]:
    """Re-raises a ``ValueError`` from the block as a ``UserError`` with the same sentence.

    Wrap only code that checks what the user gave (parsing options, loading
    their files), where a ``ValueError`` means bad input; a ``ValueError``
    raised anywhere else is a bug and must keep its traceback.
    """
    try:
        yield
    except UserError:
        raise
    except ValueError as err:
        raise UserError(str(err)) from err
