"""The ``fesrun`` command: parse, call one library function, print. No logic lives here."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape

from . import __version__
from .display import comparison_table, fits_table, format_duration, protocol_progress, summary_table
from .errors import FesrunError, InputError

app = typer.Typer(
    help="Identify, run and compare FES knee-extension experiments -- on a rig or on the built-in simulator.\n\n"
         "Everything runs on a simulated rig (a virtual participant) unless told otherwise, so it works "
         "without hardware. Start with `fesrun demo`.",
    no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
protocol_app = typer.Typer(help="Check protocol files; list the step kinds they may use.", no_args_is_help=True)
app.add_typer(protocol_app, name="protocol")

console = Console()
err_console = Console(stderr=True)

SubjectsDir = Annotated[Path, typer.Option("--subjects", help="Folder of subject files (identified subjects are "
                                                              "written here).")]
ResultsDir = Annotated[Path, typer.Option("--results", help="Folder of session files (results/<SUBJECT>/*.h5).")]
Seed = Annotated[Optional[int], typer.Option("--seed", min=0, max=2**63 - 1, help="Seed of the simulated sensor noise; the same seed gives "
                                                            "the same run. Default: random (recorded in the file).")]
Realtime = Annotated[bool, typer.Option("--realtime", help="Pace the simulator at wall-clock speed (demos, "
                                                           "hardware-in-the-loop). Default: as fast as it can.")]
RigFile = Annotated[Optional[Path], typer.Option("--rig", help="Rig settings YAML (sensor noise, current "
                                                               "resolution, ceiling, slew limit...). Default: "
                                                               "the built-in simulated rig.")]


def _fail(exc: FesrunError) -> None:
    err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
    raise typer.Exit(exc.exit_code) from None


def _report_identify(outcome, compare_with_plant: bool = False) -> None:
    from .validation import compare
    for path in outcome.stale_marked:
        console.print(f"[yellow]note:[/] an earlier session that did not finish was marked aborted: {escape(str(path))}")
    console.print(fits_table(outcome.fits, outcome.alternatives))
    for fit in outcome.fits.values():
        for warning in fit.warnings:
            console.print(f"[yellow]warning ({fit.group}):[/] {escape(warning)}")
    shaped = {k: v for k, v in outcome.clamp_counts.items() if v}
    if shaped:
        console.print("stimulation clamp changed " + ", ".join(f"{v} command(s) ({k})" for k, v in shaped.items())
                      + " -- see the 'clamp' column of the results file")
    if compare_with_plant:
        console.print(comparison_table(compare(outcome.subject, outcome.plant)))
    console.print(f"subject file: [bold]{escape(str(outcome.subject_path))}[/]")
    console.print(f"session file: [bold]{escape(str(outcome.results_path))}[/]")


def _identify(subject: str, protocol: Path | None, plant: Path | None, seed, realtime: bool, subjects: Path,
              results: Path, rig: Path | None, compare_with_plant: bool = False) -> None:
    from .plans import summarize
    from .session import prepare_identify, run_identify
    try:
        prepared = prepare_identify(subject, protocol, plant, seed, subjects, results, rig)
        summary = summarize(prepared.protocol)
        console.print(escape(f"identify {subject} with protocol {prepared.protocol.path} "
                             f"({format_duration(summary.duration_s)}) on the simulated rig, virtual participant "
                             f"{prepared.plant.id} ({prepared.plant_path}), seed {prepared.seed}"))
        with protocol_progress(console, summary.duration_s) as progress:
            outcome = run_identify(prepared, realtime=realtime, progress=progress)
    except FesrunError as exc:
        _fail(exc)
    _report_identify(outcome, compare_with_plant)


@app.command(help=(
    "Run the identification protocol and fit every model parameter.\n\n"
    "Runs each step (threshold/saturation ramp, push/pull holds, isometric contractions, pendulum drops, "
    "sinusoidal stimulation, fatigue protocol), streams every sample to RESULTS/SUBJECT/<time>_identify.h5, "
    "fits each parameter group, prints the fitted values with their fit RMS, and writes SUBJECTS/SUBJECT.yaml "
    "(an earlier version is kept under SUBJECTS/history/). Ctrl-C stops stimulation at once and keeps the data.\n\n"
    "Exit codes: 0 done, 1 the run stopped (data kept), 2 bad input (nothing stimulated)."))
def identify(
    subject: Annotated[str, typer.Argument(help="Subject id, e.g. P1. Its fitted parameters go to "
                                               "SUBJECTS/<SUBJECT>.yaml.")],
    protocol: Annotated[Optional[Path], typer.Option(help="Identification protocol YAML. Default: the built-in "
                                                          "protocols/identify.yaml (all tests of the source).")] = None,
    plant: Annotated[Optional[Path], typer.Option(help="Plant file of the virtual participant to simulate (same "
                                                       "format as a subject file). Default: the virtual participant "
                                                       "named SUBJECT (subjects/virtual/).")] = None,
    seed: Seed = None,
    realtime: Realtime = False,
    subjects: SubjectsDir = Path("subjects"),
    results: ResultsDir = Path("results"),
    rig: RigFile = None,
) -> None:
    """Run the identification protocol and fit every model parameter."""
    _identify(subject, protocol, plant, seed, realtime, subjects, results, rig)


@app.command(help=(
    "Run a short simulated session end to end on the built-in participant P1.\n\n"
    "Identifies subject DEMO from virtual participant P1 with the short protocol protocols/demo.yaml, prints the "
    "fitted parameters and how close they are to P1's true values, and writes SUBJECTS/DEMO.yaml and "
    "RESULTS/DEMO/*.h5."))
def demo(
    subjects: SubjectsDir = Path("subjects"),
    results: ResultsDir = Path("results"),
    seed: Seed = 1,
    realtime: Realtime = False,
) -> None:
    """Run a short simulated session end to end on the built-in participant P1."""
    from .protocols import builtin_protocol
    from .subjects import find_virtual_subject
    _identify("DEMO", builtin_protocol("demo"), find_virtual_subject("P1"), seed, realtime, subjects, results, None,
              compare_with_plant=True)


@app.command(help=(
    "Fit a recorded identification session again, without stimulating.\n\n"
    "Reads RESULTS_FILE (a results/<SUBJECT>/*_identify.h5), fits every completed step as `identify` does, "
    "prints the table and writes SUBJECTS/<SUBJECT>.yaml (an earlier version is kept under SUBJECTS/history/). "
    "Use it after a fit failed or a session was stopped (its completed steps count), or to fit old data with a "
    "newer fesrun. The session file is only read."))
def refit(
    results_file: Annotated[Path, typer.Argument(help="Session file of an identification.")],
    subjects: SubjectsDir = Path("subjects"),
) -> None:
    """Fit a recorded identification session again, without stimulating."""
    from .session import refit_session
    try:
        outcome = refit_session(results_file, subjects)
    except FesrunError as exc:
        _fail(exc)
    _report_identify(outcome)


@protocol_app.command("check", help=(
    "Validate a protocol and print its dry run (steps, duration, peak current); nothing runs.\n\n"
    "Every problem is reported as FILE:LINE: message, with exit code 2."))
def protocol_check(
    file: Annotated[Path, typer.Argument(help="Protocol YAML file to check.")],
    subject: Annotated[Optional[Path], typer.Option(help="Subject file of the participant it is for: steps may then "
                                                         "use what it holds (e.g. current_mA: saturation without "
                                                         "a ramp), as `identify` allows.")] = None,
) -> None:
    """Validate a protocol and print its dry run; nothing runs."""
    from .session import check_protocol
    try:
        protocol, summary = check_protocol(file, subject)
    except FesrunError as exc:
        _fail(exc)
    console.print("[green]ok[/]: " + escape(f"{file} -- protocol '{protocol.name}', {len(protocol.steps)} steps, "
                                            f"{protocol.sample_rate_Hz:g} Hz"))
    console.print(summary_table(summary))
    console.print(escape(f"total duration {format_duration(summary.duration_s)}; peak current {summary.peak_text}"))


@protocol_app.command("kinds", help=(
    "List the step kinds a protocol may use, with every setting, its default, allowed range and meaning.\n\n"
    "Angles are anatomical knee angles in degrees (0 = full extension), durations in s, currents in mA. "
    "A step is written as a one-key mapping: `- push_pull: {knee_deg: [0, 10, 20, 40, 60]}`."))
def protocol_kinds(
    kind: Annotated[Optional[str], typer.Argument(help="Show only this kind.")] = None,
) -> None:
    """List the protocol step kinds and their settings."""
    from .display import step_kinds_table
    from .protocols import STEP_KINDS
    if kind is not None and kind not in STEP_KINDS:
        _fail(InputError(f"unknown step kind {kind!r}; the kinds are: {', '.join(STEP_KINDS)}"))
    console.print(step_kinds_table(STEP_KINDS, kind))


def _version(value: bool) -> None:
    if value:
        console.print(f"fesrun {__version__}")
        raise typer.Exit()


@app.callback()
def _main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                help="Print the version and exit.")] = False) -> None:
    pass


def main() -> None:
    """Entry point of the ``fesrun`` console script."""
    app()
