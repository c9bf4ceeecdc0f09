"""The benchmark's signal handling: SIGTERM and SIGINT end a run with 143 / 130 even when the handler's
exception is swallowed where it lands (used by :mod:`bench.executor`, :mod:`bench.ray_backend` and
:mod:`bench._cli`)."""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any, Callable

__all__ = ["install_signal_handlers", "raise_if_signalled"]


#: The signals the handlers of :func:`install_signal_handlers` received (cleared at each install). An
#: exception a handler raises can be swallowed where it lands (inside a ctypes callback, e.g. numba
#: loading its kernel cache, it is printed and ignored); the record is not: :func:`raise_if_signalled`.
_RECEIVED: list[int] = []


def install_signal_handlers() -> Callable[[], None]:
    """SIGTERM -> ``SystemExit(143)`` (and SIGINT -> ``KeyboardInterrupt``, unless SIGINT is ignored or
    handled by someone else) in the main thread, each signal also recorded for :func:`raise_if_signalled`;
    returns a function that restores the old handlers."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _RECEIVED.clear()
    old_term, old_int = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)

    def on_term(signum, frame):
        _RECEIVED.append(signum)
        raise SystemExit(143)

    def on_int(signum, frame):
        _RECEIVED.append(signum)
        raise KeyboardInterrupt

    old_hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        """A handler's exception that a ctypes callback swallowed: not printed; the signal is sent again in a
        moment (when control is likely back in Python), and :func:`raise_if_signalled` raises it anyway."""
        if not (_RECEIVED and info.exc_type in (SystemExit, KeyboardInterrupt)):
            old_hook(info)
            return
        sig, handler = (signal.SIGTERM, on_term) if info.exc_type is SystemExit else (signal.SIGINT, on_int)

        def again() -> None:
            if signal.getsignal(sig) is handler:  # (not once the handlers are restored)
                os.kill(os.getpid(), sig)

        timer = threading.Timer(0.1, again)
        timer.daemon = True
        timer.start()

    signal.signal(signal.SIGTERM, on_term)
    if old_int is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_int)
    sys.unraisablehook = unraisable

    def restore() -> None:
        _RECEIVED.clear()  # (raised by now, where it counted)
        signal.signal(signal.SIGTERM, old_term)
        if old_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, old_int)
        if sys.unraisablehook is unraisable:
            sys.unraisablehook = old_hook

    return restore


def raise_if_signalled() -> None:
    """Raise (again) for a SIGTERM (``SystemExit(143)``) or SIGINT (``KeyboardInterrupt``) the handlers of
    :func:`install_signal_handlers` received, in case the handler's exception was swallowed where it
    landed (a signal during the kernel compile / cache load, inside numba's ctypes callback)."""
    if _RECEIVED:
        if signal.SIGTERM in _RECEIVED:
            raise SystemExit(143)
        raise KeyboardInterrupt
