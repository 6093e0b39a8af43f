"""``korol-stage report``: the comparison tables (Markdown, CSV) and the success bar chart."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages import paths
from stages.common import read_params, stage


@stage(raw=True)
def report(
    metrics: Annotated[Path, typer.Option(help="Folder of the metrics JSON files.")] = paths.METRICS,
    out: Annotated[Path, typer.Option(help="Folder for results.md and results.csv.")] = paths.REPORTS,
    chart: Annotated[Path, typer.Option(help="Success-rate bar chart PNG.")] = paths.SUCCESS_CHART,
    curves: Annotated[Path, typer.Option(help="Folder of the training curves (<task>/korol.csv).")] = paths.PLOTS / "train",
    loss_chart: Annotated[Path, typer.Option(help="KOROL loss-curve PNG.")] = paths.LOSS_CHART,
    readme: Annotated[list[Path] | None, typer.Option(
        help="Also rewrite the generated blocks of this Markdown file: the results (report:begin) and "
             "what is reproduced (reproduced:begin, from reports/*.csv); repeatable.")] = None,
    profile: Annotated[Path | None, typer.Option(
        help="Aggregate this profile's DVC experiments over its seeds instead (reports/<profile>.md, .csv).")] = None,
    run: Annotated[list[str] | None, typer.Option(
        help="With --profile: SEED=FOLDER, the metrics folder of a run of the profile made without "
             "dvc exp (a dvc repro in a copy on another machine; its params.yaml beside the folder); "
             "its tasks that are not all evaluated yet are left out. Repeatable.")] = None,
    params: Path = Path("params.yaml"),
    set_: list[str] | None = None,
) -> None:
    """Tabulate every task x method x case distribution of params.yaml from the metrics files
    (with --profile: the mean and spread over the profile's seeds, beside the paper's Table 1)."""
    from korol.errors import KorolError
    from korol.reporting.profile_report import profile_report, rewrite_blocks
    from korol.reporting.report import write_report

    if profile is not None:
        return typer.echo(profile_report(profile, params, out, set_ or (), run or ()))
    if run:
        raise KorolError("--run goes with --profile (the runs of a profile's seeds)")
    p = read_params(params, set_)
    text, n_rows, drew_loss = write_report(p, metrics, out, chart, curves, loss_chart)
    for path in readme or ():
        rewrite_blocks(path, text, out)
    typer.echo(f"report of {len(p.base.tasks)} tasks, {n_rows} rows -> {out / 'results.md'}, "
               f"{out / 'results.csv'}, {chart}" + (f", {loss_chart}" if drew_loss else "")
               + (f"; rewrote the blocks in {', '.join(map(str, readme))}" if readme else ""))
