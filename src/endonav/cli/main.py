"""The ``endonav`` command line.

Each pipeline stage registers its own commands from its ``commands`` module;
this module only assembles them and turns user mistakes into one line on
stderr (``error: ...``, exit code 2) instead of a traceback; a pass that
cannot be served (:class:`~endonav.errors.PassInfeasible`, not the user's
fault) is one line too, with exit code 1.
"""

from __future__ import annotations

import importlib
import sys

from endonav.blas import one_blas_thread_by_default
from endonav.hugepages import no_hugepages_by_default

one_blas_thread_by_default()  # before any stage imports NumPy (endonav.blas: a second thread only spins)
no_hugepages_by_default()  # nor fresh huge pages zeroed for every large temporary (endonav.hugepages)

import typer  # noqa: E402

try:  # typer >= 0.20 vendors click
    from typer._click import exceptions as click_exc
except ImportError:  # pragma: no cover - older typer depends on click
    from click import exceptions as click_exc

from endonav.errors import EndoNavError, PassInfeasible  # noqa: E402

# Stage modules that define ``register(app)``, in pipeline order.
COMMAND_MODULES = (
    "endonav.anatomy.commands",
    "endonav.scene.commands",
    "endonav.command.commands",
    "endonav.camera.commands",
    "endonav.viewpoint.commands",
    "endonav.planning.commands",
    "endonav.sim.commands",
    "endonav.exam.commands",
    "endonav.study.commands",
    "endonav.web.commands",
)


def build_app() -> typer.Typer:
    """The typer application with every stage's commands."""
    app = typer.Typer(
        name="endonav",
        help="Language-directed robotic nasal endoscopy on patient-specific anatomy.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )

    @app.callback()
    def _root() -> None:
        """Language-directed robotic nasal endoscopy on patient-specific anatomy."""

    @app.command()
    def version() -> None:
        """Print the endonav version."""
        from endonav import __version__

        print(__version__)

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)
    return app


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 failed check or work left undone, 2 user error)."""
    app = build_app()
    command = typer.main.get_command(app)
    try:
        rv = command.main(args=argv, prog_name="endonav", standalone_mode=False)
    except PassInfeasible as exc:  # the head, scope or robot's limit: not a mistake to correct in the options
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except EndoNavError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (typer.Exit, getattr(click_exc, "Exit", typer.Exit)) as exc:
        return exc.exit_code
    except (typer.Abort, getattr(click_exc, "Abort", typer.Abort)):
        print("error: aborted", file=sys.stderr)
        return 130
    except click_exc.NoArgsIsHelpError as exc:
        print(exc.ctx.get_help() if exc.ctx else str(exc))
        return 0
    except click_exc.UsageError as exc:
        msg = exc.format_message().replace("\n", " ")
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx else ""
        print(f"error: {msg}{hint}", file=sys.stderr)
        return 2
    except click_exc.ClickException as exc:
        print(f"error: {exc.format_message()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
