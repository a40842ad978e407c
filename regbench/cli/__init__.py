"""The ``regbench`` command line: one module per command in this package, the options they share in
:mod:`.options`, terminal presentation (rich) in :mod:`.ui`. Commands are imported when invoked or listed, and
import heavy libraries only inside their functions, so that ``--help`` is instant.

Every :class:`~regbench.errors.RegbenchError` becomes a one-line ``error: ...`` on stderr and exit code 2.
"""

from __future__ import annotations

import os
import sys

if sys.argv[:1] == ["-m"] or os.path.basename(sys.argv[0]) == "regbench":  # the program itself, not an import
    import multiprocessing.process

    # ... nor a worker: one started by multiprocessing runs the program's script again to rebuild its __main__
    # (the console script `regbench` imports this module), with the program's sys.argv
    if not getattr(multiprocessing.process.current_process(), "_inheriting", False):
        from ..engine import prefork

        prefork.start_for_command_line(sys.argv[1:])  # before click: the fork server's imports gate the first pair

import click  # noqa: E402

from ..errors import RegbenchError  # noqa: E402

#: Commands that end the process without the interpreter's teardown (:func:`_exit_now`).
_FAST_EXIT = {"run"}


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    click.echo(f"warning: {message}", err=True)


def _exit_now(code) -> None:
    """Exit with SystemExit's ``code`` once the atexit handlers have run and the output is flushed, skipping the
    interpreter's teardown of every module (0.05-0.1 s after a run, a tenth of its fixed cost on a small split;
    the run folder is complete and closed by then). The usual exit where a thread is left to wait for, or where
    the output cannot be flushed (a closed pipe: Python then says so)."""
    import atexit
    import threading

    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(code)
    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:
        print(code, file=sys.stderr)
        status = 1
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        sys.exit(status)
    os._exit(status)


# Every command lives in a module of its own, imported only when invoked (or listed by --help).
_LAZY_COMMANDS = {
    "analyze": "regbench.cli.analyze:analyze",
    "compare": "regbench.cli.compare:compare",
    "robustness": "regbench.cli.robustness:robustness",
    "data": "regbench.cli.data:data",
    "export": "regbench.cli.export:export",
    "info": "regbench.cli.listing:info",
    "label": "regbench.cli.label:label",
    "list": "regbench.cli.listing:list_",
    "plot": "regbench.cli.plot:plot",
    "report": "regbench.cli.report:report",
    "rescore": "regbench.cli.rescore:rescore",
    "run": "regbench.cli.run:run",
    "show": "regbench.cli.show:show",
    "sweep": "regbench.cli.sweep:sweep",
    "train": "regbench.cli.train:train",
}


class _Group(click.Group):
    """Turns user errors into one line and an exit code, suggests close command names, loads commands lazily."""

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self._available_lazy()))

    def get_command(self, ctx, name):
        command = super().get_command(ctx, name)
        if command is None and name in self._available_lazy():
            import importlib

            module, attr = _LAZY_COMMANDS[name].split(":")
            command = getattr(importlib.import_module(module), attr)
            self.add_command(command, name)
        return command

    @staticmethod
    def _available_lazy() -> list[str]:
        import importlib.util

        return [name for name, target in _LAZY_COMMANDS.items()
                if importlib.util.find_spec(target.split(":")[0]) is not None]

    def invoke(self, ctx):
        import warnings

        from ..resources import describe, ignore_file_size_signal

        warnings.showwarning = _show_warning
        ignore_file_size_signal()
        try:
            return super().invoke(ctx)
        except RegbenchError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except Exception as exc:  # a full disk, a read-only home...: one line naming the path and what to do
            message = describe(exc)
            if message is None:
                raise
            click.echo(f"error: {message}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """As click's; as the program itself (no ``args``: they are ``sys.argv``), a command of ``_FAST_EXIT``
        ends without the interpreter's teardown. Called from Python (CliRunner, a script), click's own way."""
        if args is not None or not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            super().main(args, prog_name, complete_var, standalone_mode, **extra)
        except SystemExit as exc:
            if sys.argv[1:2] and sys.argv[1] in _FAST_EXIT:
                _exit_now(exc.code)
            raise

    def resolve_command(self, ctx, args):
        import difflib

        name = args[0] if args else None
        known = self.list_commands(ctx)
        if name and name not in known and not name.startswith("-"):
            close = difflib.get_close_matches(name, known, n=2)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            ctx.fail(f"no such command {name!r}.{hint}")
        return super().resolve_command(ctx, args)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="regbench")
def main() -> None:
    """Benchmark point-cloud registration methods on LiDAR data under perturbations.

    \b
    regbench run --method icp-p2l --split sim --limit 50
    regbench report runs/*
    regbench list methods
    """

