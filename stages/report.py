"""``korol-stage report``: the comparison tables (Markdown, CSV) and the success bar chart."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import read_params, stage


@stage(raw=True)
def report(
    metrics: Annotated[Path, typer.Option(help="Folder of the metrics JSON files.")] = Path("metrics"),
    out: Annotated[Path, typer.Option(help="Folder for results.md and results.csv.")] = Path("reports"),
    chart: Annotated[Path, typer.Option(help="Success-rate bar chart PNG.")] = Path("plots/report/success.png"),
    curves: Annotated[Path, typer.Option(help="Folder of the training curves (<task>/korol.csv).")] = Path("plots/train"),
    loss_chart: Annotated[Path, typer.Option(help="KOROL loss-curve PNG.")] = Path("plots/report/loss.png"),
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
    from korol.reporting.report import (bar_chart, collect, loss_curves, markdown,
                                         multi_task_markdown, write_csv)
    from korol.tasks import get_task

    if profile is not None:
        _profile_report(profile, params, out, set_ or (), run or ())
        return
    if run:
        raise KorolError("--run goes with --profile (the runs of a profile's seeds)")
    p = read_params(params, set_)
    tasks = list(p.base.tasks)
    rules = {t: get_task(t).margin_rule for t in tasks}
    rows, missing = collect(metrics, tasks, p.base.methods, p.base.closed_loop,
                            {t: p.base.multi_task for t in p.base.multi_tasks if p.base.multi_task})
    if missing:
        raise KorolError("missing metrics files (run their evaluate stage first): "
                         + ", ".join(str(m) for m in missing))
    text = markdown(rows, rules)
    if p.base.multi_task:
        pairs = []
        for name in p.base.multi_task:
            single = str(p.methods[name]["method"]).removesuffix("-multi")
            pairs.append((name, single if single in p.base.methods else None))
        text += multi_task_markdown(rows, p.base.multi_tasks, pairs)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    write_csv(rows, out / "results.csv")
    bar_chart(rows, chart)
    korol_curves = {t: curves / t / "korol.csv" for t in tasks if (curves / t / "korol.csv").is_file()}
    if korol_curves:
        loss_curves(korol_curves, loss_chart)
    for path in readme or ():
        _rewrite_blocks(path, text, out)
    typer.echo(f"report of {len(tasks)} tasks, {len(rows)} rows -> {out / 'results.md'}, "
               f"{out / 'results.csv'}, {chart}" + (f", {loss_chart}" if korol_curves else "")
               + (f"; rewrote the blocks in {', '.join(map(str, readme))}" if readme else ""))


def _rewrite_blocks(path: Path, results: str, reports: Path) -> None:
    """Rewrite the results and the what-is-reproduced blocks that ``path`` holds (one at least)."""
    from korol.errors import KorolError
    from korol.reporting import report, reproduced

    text = path.read_text()
    blocks = [(report.BEGIN, report.END, lambda: results),
              (reproduced.BEGIN, reproduced.END, lambda: reproduced.markdown(reports))]
    found = [b for b in blocks if report.has_block(text, b[0], b[1])]
    if not found:
        raise KorolError(f"{path}: holds neither a '{report.BEGIN}' nor a '{reproduced.BEGIN}' block "
                         "(add the begin and end markers on lines of their own)")
    for begin, end, make in found:
        text = report.replace_block(text, make(), begin, end)
    path.write_text(text)


def _folder_runs(specs, prof, p) -> tuple[dict[int, Path], dict[int, dict[str, list[str]]],
                                          dict[int, dict[str, list[str]]]]:
    """``{seed: metrics folder}`` of ``--run SEED=FOLDER``, ``{seed: {task: variants}}``: the
    variants (of those the run's own params.yaml names) whose metrics files the run's dvc.lock
    says this run made (``repo.current_outputs``), not ones left from an earlier checkout, and
    ``{seed: {task: variants}}`` of all the ones its params name."""
    from korol.errors import KorolError
    from korol.reporting import repo, seeds

    if prof.sweep_key:
        raise KorolError(f"--run: profile {prof.name} sweeps {prof.sweep_key}; give its runs as DVC experiments")
    runs, tasks, named = {}, {}, {}
    for spec in specs:
        seed, sep, folder = spec.partition("=")
        if not sep or not seed.isdigit() or not folder:
            raise KorolError(f"--run {spec!r}: expected SEED=FOLDER, e.g. --run 1=../p10-seed1/metrics")
        seed, folder = int(seed), Path(folder)
        if seed not in prof.seeds:
            raise KorolError(f"--run {spec}: seed {seed} is not one of the profile's seeds {list(prof.seeds)}")
        base = seeds.run_base(folder) if folder.is_dir() else None
        if base is None:
            raise KorolError(f"--run {spec}: expected a metrics folder with the params.yaml it ran beside it")
        if base.get("seed") != seed:
            raise KorolError(f"--run {spec}: {folder.parent / 'params.yaml'} has base.seed {base.get('seed')}, "
                             f"not {seed}; name the run's own seed")
        evaluated, closed = seeds.ran(folder, p.base.tasks, p.base.methods, p.base.closed_loop)
        current = {c.resolve() for c in repo.current_outputs(folder.parent)}  # by its dvc.lock
        runs[seed] = folder
        done = {t: [m for m in methods if all((folder / t / f"{m}{suffix}.json").resolve() in current
                                              for suffix in ("", *(("_closed_loop",) if m in closed else ())))]
                for t, methods in evaluated.items()}
        tasks[seed] = {t: done_t for t, done_t in done.items() if done_t}
        named[seed] = evaluated
    return runs, tasks, named


def _not_finished(missing: dict[str, list[str]]) -> str:
    """What a ``--run`` folder has not evaluated: ``dp-gt on every task`` when each task lacks the
    same variants, else ``door: dp-gt; tool: kodex, dp-gt``."""
    lists = {tuple(v) for v in missing.values()}
    if len(lists) == 1 and len(missing) > 1:
        return f"{', '.join(next(iter(lists)))} on every task"
    return "; ".join(f"{t}: {', '.join(v)}" for t, v in missing.items() if v)


def _variant(label: str) -> str:
    """The variant of a report row's method label (``korol-reference (refit_every=1)``: a swept one)."""
    return label.split(" (")[0]


def _profile_report(path: Path, params: Path, out: Path, extra: tuple[str, ...] = (),
                    run_specs: tuple[str, ...] = ()) -> None:
    import tempfile

    from korol import atomic
    from korol.config import load_params
    from korol.errors import KorolError
    from korol.reporting import repo, seeds
    from korol.profiles import load_profile

    prof = load_profile(path, params, extra=extra)  # --set as the experiments got it (base.tasks=[door])
    p = load_params(params, prof.overrides)
    demos = p.generate_demos.num_demos - round(p.build_dataset.val_fraction * p.generate_demos.num_demos)
    rows, found = [], set()
    ran: dict[str, dict[str, list[str]]] = {}  # each run found: {task: the variants it evaluated}
    folders, folder_tasks, folder_named = _folder_runs(run_specs, prof, p) if run_specs else ({}, {}, {})
    with tempfile.TemporaryDirectory() as tmp:
        for point, _ in prof.points():
            names = {seed: name for p_, seed, name, _ in prof.runs() if p_ == point}
            runs = repo.experiment_metrics(Path("."), names, Path(tmp), missing_ok=True)
            for seed, folder in runs.items():  # by its own params: a run of fewer tasks or variants
                ran[names[seed]] = seeds.ran(folder, p.base.tasks, p.base.methods)[0]  # closed loop: of methods
            found |= {names[s] for s in runs}
            runs.update(folders)  # a seed's --run folder stands for its experiment
            ran.update({names[s]: folder_tasks[s] for s in folders})
            found |= {names[s] for s in folders if folder_tasks[s]}
            for row in seeds.aggregate(runs, p.base.tasks, p.base.methods, p.base.closed_loop, only=folder_tasks):
                # the references and the expert run on the same cases whatever the swept value
                row.method = f"{row.method} ({point})" if point and row.mode not in ("reference", "expert") else row.method
                rows.append(row)
    rows = _dedupe(rows)
    # Seeds whose experiments are not here (DVC keeps experiments as local git refs: a new clone
    # has none) keep their results from the committed report instead of losing them.
    labels = [point for point, _ in prof.points()]
    recorded_csv = out / f"{prof.name}.csv"

    def point_of(row) -> str:
        label = row.method.rpartition(" (")[2].rstrip(")") if row.method.endswith(")") else ""
        return label if label in labels else labels[0]

    # (task, variant, mode, distribution, seed) measured now: a run that evaluated a variant on some
    # case distributions (only `reference`, say) keeps the committed rates of the others
    measured = {(r.task, _variant(r.method), r.mode, r.distribution, s) for r in rows for s in r.rates}

    def whole(row, seed: int) -> bool:
        """The run of ``seed`` did not evaluate ``row``'s variant on its task at all."""
        done = ran.get(prof.experiment_name(seed, point_of(row)), {}).get(row.task, ())  # what that run evaluated
        return not done or (_variant(row.method) not in done and row.mode != "expert")  # the expert: with any

    def profiled(row, seed: int) -> bool:
        return (seed in prof.seeds and row.task in p.base.tasks
                and _variant(row.method) in (*p.base.methods, *p.base.closed_loop, "expert"))

    def keep(row, seed: int) -> bool:
        return profiled(row, seed) and (
            whole(row, seed) or (row.task, _variant(row.method), row.mode, row.distribution, seed) not in measured)

    kept = set()
    if recorded_csv.is_file():
        recorded = seeds.read_csv(recorded_csv)
        kept = {prof.experiment_name(s, point_of(r)) for r in recorded for s in r.rates
                if profiled(r, s) and whole(r, s)}
        rows = seeds.fill_in(rows, recorded, keep)
    # a --run folder's gaps: what its params name that neither it nor the committed CSV gave a rate
    have = {(r.task, _variant(r.method), seed) for r in rows for seed in r.rates}
    unfinished = {}
    for seed, named in folder_named.items():
        gaps = {t: [m for m in ms if (t, m, seed) not in have] for t, ms in named.items()}
        if any(gaps.values()):
            unfinished[seed] = gaps
    # the profile's order (tasks, then variants, swept values, distributions), whichever run came first
    variants = [*p.base.methods, *p.base.closed_loop, "expert"]
    dists = list(dict.fromkeys(r.distribution for r in rows))
    rows.sort(key=lambda r: (p.base.tasks.index(r.task), variants.index(_variant(r.method)),
                             labels.index(point_of(r)), r.mode, dists.index(r.distribution)))
    swept = prof.sweep_key.split(".")[1] if prof.sweep_key and prof.sweep_key.startswith("methods.") else None
    paper_rows = prof.paper_rows(swept, p.base.tasks[0]) if swept else {}
    if not rows:
        raise KorolError(f"{path}: no results to tabulate yet (none of its runs has finished an evaluation); "
                         f"nothing written to {out}")
    if not found and not kept:
        raise KorolError(f"{path}: none of its experiments has run here (dvc exp list; korol-stage profile {path} --run)")
    absent = [name for _, _, name, _ in prof.runs() if name not in found | kept]
    reported = {_variant(r.method) for r in rows}
    unrun = [m for m in p.base.methods if m not in reported]  # added to the profile after its runs
    text = (f"### Profile {prof.name}: {demos} training demos, {_count(len(found | kept), 'run')}"
            + (f" (not run yet: {', '.join(absent)})" if absent else "")
            + (f"; variants no experiment ran yet: {', '.join(unrun)}" if unrun else "")
            + (f"; {len(kept)} of them from the committed {recorded_csv} (their experiments are not in this "
               "repository)" if kept else "")
            + "".join(f"; seed {seed} has no results for {_not_finished(missing)} (not in its --run folder nor "
               "the committed CSV)"
                      for seed, missing in unfinished.items())
            + f"\n\n{prof.description}\n\n" + seeds.markdown(rows, demos, paper_rows))
    atomic.write_text(out / f"{prof.name}.md", text)  # makes the folder
    seeds.write_csv(rows, out / f"{prof.name}.csv")
    typer.echo(f"{prof.name}: {len(rows)} rows from {_count(len(found), 'experiment')}"
               + (f" and {len(kept)} kept from {recorded_csv}" if kept else "")
               + f" -> {out / (prof.name + '.md')}, {out / (prof.name + '.csv')}")


def _count(n: int, noun: str) -> str:
    """``1 run``, ``5 runs``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _dedupe(rows):
    """The references and the expert run in every swept experiment alike: keep each one's first row."""
    seen, out = set(), []
    for r in rows:
        key = (r.task, r.method, r.mode, r.distribution)
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out
