"""A profile's report (``korol-stage report --profile``): its runs over seeds, from its DVC
experiments, from copies of the repository that ran it (``--run SEED=FOLDER``, each file checked
against that copy's dvc.lock) and from the committed CSV for seeds that are neither."""

from __future__ import annotations

from pathlib import Path

from korol.errors import KorolError

__all__ = ["profile_report", "rewrite_blocks"]


def _folder_runs(specs, prof, p) -> tuple[dict[int, Path], dict[int, dict[str, list[str]]],
                                          dict[int, dict[str, list[str]]]]:
    """``{seed: metrics folder}`` of ``--run SEED=FOLDER``, ``{seed: {task: variants}}``: the
    variants (of those the run's own params.yaml names) whose metrics files the run's dvc.lock
    says this run made (``repo.current_outputs``), not ones left from an earlier checkout, and
    ``{seed: {task: variants}}`` of all the ones its params name."""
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
        evaluated, closed = seeds.ran(folder, p.base.tasks, p.base.methods, p.base.closed_loop, p.base.multi_per_task)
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


def profile_report(path: Path, params: Path, out: Path, extra: tuple[str, ...] = (),
                   run_specs: tuple[str, ...] = ()) -> str:
    """Write ``out/<profile>.md`` and ``.csv``: the mean and spread over the profile's seeds of
    each task x variant x distribution, from its DVC experiments here, the ``--run SEED=FOLDER``
    folders (``run_specs``) and, for seeds that are neither, the committed CSV; return the
    summary line. ``extra`` are ``--set`` overrides as the experiments got them."""
    import tempfile

    from korol import atomic
    from korol.config import load_params
    from korol.reporting import repo, seeds
    from korol.profiles import load_profile

    prof = load_profile(path, params, extra=extra)  # --set as the experiments got it (base.tasks=[door])
    p = load_params(params, prof.overrides)
    multi = p.base.multi_per_task  # {task: multi-task variants}
    demos = p.generate_demos.num_demos - round(p.build_dataset.val_fraction * p.generate_demos.num_demos)
    rows, found = [], set()
    ran: dict[str, dict[str, list[str]]] = {}  # each run found: {task: the variants it evaluated}
    folders, folder_tasks, folder_named = _folder_runs(run_specs, prof, p) if run_specs else ({}, {}, {})
    with tempfile.TemporaryDirectory() as tmp:
        for point, _ in prof.points():
            names = {seed: name for p_, seed, name, _ in prof.runs() if p_ == point}
            runs = repo.experiment_metrics(Path("."), names, Path(tmp), missing_ok=True)
            for seed, folder in runs.items():  # by its own params: a run of fewer tasks or variants
                ran[names[seed]] = seeds.ran(folder, p.base.tasks, p.base.methods, multi=multi)[0]  # closed loop: of methods
            found |= {names[s] for s in runs}
            runs.update(folders)  # a seed's --run folder stands for its experiment
            ran.update({names[s]: folder_tasks[s] for s in folders})
            found |= {names[s] for s in folders if folder_tasks[s]}
            for row in seeds.aggregate(runs, p.base.tasks, p.base.methods, p.base.closed_loop, only=folder_tasks,
                                       multi=multi):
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
                and _variant(row.method) in (*p.base.methods, *p.base.closed_loop, *multi.get(row.task, ()), "expert"))

    def keep(row, seed: int) -> bool:
        return profiled(row, seed) and (
            whole(row, seed) or (row.task, _variant(row.method), row.mode, row.distribution, seed) not in measured)

    kept, recorded = set(), []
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
    # the profile's order (tasks, then variants, swept values, distributions); the distributions in the
    # committed report's order, then any new one, whichever run came first
    variants = [*p.base.methods, *p.base.closed_loop, *p.base.multi_task, "expert"]
    dists = list(dict.fromkeys(r.distribution for r in (*recorded, *rows)))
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
    unrun = [m for m in (*p.base.methods, *(p.base.multi_task if multi else ()))
             if m not in reported]  # added to the profile after its runs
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
    return (f"{prof.name}: {len(rows)} rows from {_count(len(found), 'experiment')}"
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


def rewrite_blocks(path: Path, results: str, reports: Path) -> None:
    """Rewrite the results (``results``) and the what-is-reproduced (from ``reports/*.csv``)
    blocks that the Markdown file ``path`` holds (one at least)."""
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
