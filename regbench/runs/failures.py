"""Two kinds of failed pair: the method's failures and the machine's.

- ``method``: the method raised, returned a non-finite or non-rigid transform, crashed its worker (SIGSEGV,
  SIGABRT, a non-zero exit...) or ran past the timeout. Rerunning it gives the same failure: it is a result.
- ``machine``: the worker was killed from outside (SIGKILL from the OOM killer or a user, SIGTERM, SIGHUP): the
  method did not get to finish. ``--resume`` retries these; ``--retry-failed`` retries every failed pair.
- ``data``: the pair the method would be given is not data: a cloud left empty or with non-finite coordinates
  by the perturbations (a crop that keeps nothing, noise that overflows float32). The method is not called;
  rerunning gives the same failure.
"""

from __future__ import annotations

import signal

METHOD = "method"
MACHINE = "machine"
DATA = "data"
KINDS = (METHOD, MACHINE, DATA)
# signals a process gets from outside; SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT come from its own code
EXTERNAL_SIGNALS = frozenset({signal.SIGKILL, signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGQUIT,
                              signal.SIGPIPE, signal.SIGUSR1, signal.SIGUSR2, signal.SIGALRM})


def kind_of_exit(exitcode: int | None) -> str:
    """The kind of failure of a worker that ended with ``exitcode`` (negative: killed by that signal)."""
    if exitcode is not None and exitcode < 0:
        try:
            if signal.Signals(-exitcode) in EXTERNAL_SIGNALS:
                return MACHINE
        except ValueError:
            pass
    return METHOD


def stored_kind(status: str, failure: str | None, error: str | None) -> str | None:
    """The kind of a stored row; rows written before kinds were recorded are read from their error text."""
    if status != "failed":
        return None
    if failure in KINDS:
        return failure
    prefix = "worker process killed by "
    if error and error.startswith(prefix):
        try:
            return kind_of_exit(-signal.Signals[error[len(prefix):].split()[0]].value)
        except KeyError:
            pass
    return METHOD


def to_rerun(rows: list[tuple[str, str, str | None, str | None]], retry_failed: bool) -> set[str]:
    """Pair ids of stored rows ``(pair_id, status, failure, error)`` that this run evaluates again."""
    return {pair_id for pair_id, status, failure, error in rows
            if status == "failed" and (retry_failed or stored_kind(status, failure, error) == MACHINE)}
