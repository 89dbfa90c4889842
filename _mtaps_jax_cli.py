"""The console scripts' launcher (`mtaps`, `tune`), outside the package so that it runs
before the package (and JAX) is imported: Ctrl-C is handled from the first instant.

While `mtaps_jax` imports (two to three seconds of JAX and XLA), a Ctrl-C ends the
command at once with its one line and exit status 130 (`os._exit`: nothing has been
written yet), rather than raising, since an import that catches every exception can
swallow a `KeyboardInterrupt` (one pressed half a second in was lost so, and the
command ran to its end) and one raised elsewhere in the imports printed a traceback;
the watchdog below covers the imports' compiled parts. While the command runs, Ctrl-C
raises as usual and is recorded too: one raised where Python can only report it (a
garbage-collection callback, an object's finaliser: `sys.unraisablehook`) would print a
traceback and let the command run on, so the launcher's hook ends the command there
instead, with the one line and status 130. After the command returns, a Ctrl-C has
nothing left to stop: it is ignored, where it would interrupt JAX's clean-up at the interpreter's exit with a traceback. An interrupted
command leaves at once (`os._exit`), without the interpreter's teardown, which would
wait on (or crash in) XLA's threads still running a dispatched computation; its
outputs are written atomically, so none is left half-written either way.

Python runs a signal's handler only between the main thread's bytecodes: compiled
code that checks no signal holds a Ctrl-C back until it returns (LAPACK; `tune` once
acted on a Ctrl-C during its first compilation 47 s later, where XLA's compiler now
returns at once). A watchdog thread wakes on the signal itself
(`signal.set_wakeup_fd`; such code releases the GIL): where the main thread's handler
has not run within `GRACE_S`, it ends the command with the same line and status. The command's own clean-up (a folder
`reproduce` made) is then skipped; its outputs, written atomically, are not
touched."""

from __future__ import annotations

import os
import signal
import sys

EXIT_INTERRUPTED = 130
INTERRUPTED = "mtaps: interrupted; no output file was written or left half-written"
GRACE_S = 1.0
"""s a Ctrl-C is left to the main thread's handler before the watchdog ends the
command (the module's text)."""


def _launch(entry: str) -> int:
    pressed: list[bool] = []
    guard = signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # a background job's ignored Ctrl-C stays so
    if guard:
        signal.signal(signal.SIGINT, _leave)
        _watchdog(pressed)
    from mtaps_jax import cli
    if guard:
        signal.signal(signal.SIGINT, _interrupt(pressed))
        sys.unraisablehook = _unraisable(sys.unraisablehook)
    code = getattr(cli, entry)()
    if guard:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if pressed and code != EXIT_INTERRUPTED:  # raised where Python only reports it (a gc callback)
        print("mtaps: interrupted, but the Ctrl-C was lost inside JAX and the command ran to its end: its "
              "outputs are complete", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


def _leave(signum, frame) -> None:
    """The start-up's Ctrl-C handler: nothing is written yet, so the command ends at once."""
    sys.stdout.flush()
    print(INTERRUPTED, file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


def _unraisable(default):
    """A `sys.unraisablehook` that ends the command on a `KeyboardInterrupt` Python can
    only report (raised in a finaliser or a garbage-collection callback, JAX has one),
    as the Ctrl-C handler would have; other reports go to `default`."""
    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            _leave(signal.SIGINT, None)
        default(unraisable)

    return hook


def _interrupt(pressed: list):
    """A Ctrl-C handler that raises `KeyboardInterrupt` as Python's does, and records that
    it came: raised inside a garbage-collection callback (JAX has one), Python prints
    it as "ignored" and goes on, and the command would end as if nothing happened."""
    def handler(signum, frame):
        pressed.append(True)
        raise KeyboardInterrupt

    return handler


def _watchdog(pressed: list) -> None:
    """A daemon thread that ends the command where a Ctrl-C's handler has not run
    within `GRACE_S` of the signal (the main thread held in XLA's C++)."""
    import threading
    import time

    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)

    def watch():
        while True:
            got = os.read(r, 64)
            if signal.SIGINT not in got:
                continue
            seen = len(pressed)
            time.sleep(GRACE_S)
            if len(pressed) == seen:  # the handler has not run: the main thread is held in C++
                sys.stdout.flush()
                print(INTERRUPTED, file=sys.stderr, flush=True)
                os._exit(EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="mtaps-interrupt", daemon=True).start()


def _exit(code: int) -> None:
    if code == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def main() -> None:
    """`mtaps`."""
    _exit(_launch("main"))


def tune() -> None:
    """`tune`."""
    _exit(_launch("tune"))
