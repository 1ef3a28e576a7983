"""Command-line interface: a thin layer over the library.

Every command lives in a module of this package and is registered on the
``goalassign`` group below. Bad input ends with a one-line ``error: ...`` on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import sys

import click

from ..errors import InputError, RequestFailed, escape, one_line


def _show_version(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    """``--version``: the installed version, or the source tree's (``goalassign.version``) when the package
    was never installed; the metadata is read only here."""
    if not value or ctx.resilient_parsing:
        return
    from ..version import version

    click.echo(f"goalassign, version {version()}")
    ctx.exit()


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=_show_version,
              help="Show the version and exit.")
def cli() -> None:
    """Decentralized multi-agent goal assignment on grids.

    Agents on an N x N grid each rank the goals (greedy, exact solvers, random,
    decentralized auctions, or a language model); rankings are resolved by
    agent index (agent 1 first) and agents walk BFS shortest paths. The score is
    the makespan. Start with `goalassign bench` to reproduce the paper's
    classical rows, or `goalassign run experiments/paper.yaml` for all of them.
    """


def _register() -> None:
    from . import core, experiment, llm, maps, study

    for module in (core, experiment, llm, maps, study):
        for command in module.COMMANDS:
            cli.add_command(command)


_register()


def _fail(message: str, code: int) -> None:
    """Print ``message`` as the one ``error:`` line (:func:`goalassign.errors.one_line`) and exit with ``code``."""
    click.echo(f"error: {one_line(message)}", err=True)
    sys.exit(code)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    try:
        code = cli.main(args=argv, prog_name="goalassign", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.UsageError as exc:
        # One line (click would print usage, a hint and the error on three).
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
        _fail(escape(exc.format_message()) + hint, exc.exit_code)  # click quotes file names as given
    except click.ClickException as exc:
        _fail(escape(exc.format_message()), exc.exit_code)
    except InputError as exc:
        _fail(str(exc), 2)
    except RequestFailed as exc:  # a model endpoint failed for good: no result was made
        _fail(str(exc), 1)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)
    except BrokenPipeError:
        sys.exit(0)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
