"""The reports' window on a repository: which outputs of a DVC pipeline its lock vouches for
(``current_outputs``) and the metrics of a profile's DVC experiments, read from their git
commits (``experiment_metrics``). Every git and DVC call of the reporting is here."""

from __future__ import annotations

import io
import subprocess
import tarfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from korol.config import find_dotted
from korol.errors import KorolError

__all__ = ["current_outputs", "experiment_metrics"]


_ABSENT = object()


def _param(tree: Any, dotted: str) -> Any:
    """``tree``'s value at a dotted key as dvc.lock names params (``evaluate.cases``), or ``_ABSENT``."""
    value, missing = find_dotted(tree, dotted)
    return _ABSENT if missing else value


def current_outputs(root: Path) -> set[Path]:
    """The output files of ``root``'s DVC pipeline (a copy of the repository that ran a profile
    with ``dvc repro``) that their stage's lock entry vouches for: the file has the locked hash,
    the stage's params in the lock equal ``root/params.yaml``'s, and each of its file deps has
    its locked hash. A metrics file left from an earlier checkout (another seed, the default
    profile's committed files) fails one of these; folder deps (code) are not hashed here."""
    import yaml
    from dvc_data.hashfile.hash import file_md5  # DVC's own hash, what it writes into dvc.lock

    root = Path(root)
    params = yaml.safe_load((root / "params.yaml").read_text()) or {}
    hashes: dict[Path, str | None] = {}

    def same(path: str, md5: str) -> bool:
        file = root / path
        if file not in hashes:
            hashes[file] = file_md5(str(file)) if file.is_file() else None
        return hashes[file] == md5

    current: set[Path] = set()
    for lock in [root / "dvc.lock", *sorted((root / "pipelines").glob("*/dvc.lock"))]:
        if not lock.is_file():
            continue
        for entry in ((yaml.safe_load(lock.read_text()) or {}).get("stages") or {}).values():
            outs = [o for o in entry.get("outs") or () if not str(o.get("md5", "")).endswith(".dir")]
            locked = (entry.get("params") or {}).get("params.yaml") or {}
            if not outs or any(_param(params, key) != value for key, value in locked.items()):
                continue
            deps = [d for d in entry.get("deps") or () if not str(d.get("md5", "")).endswith(".dir")]
            if all(same(d["path"], d["md5"]) for d in deps):
                current |= {root / o["path"] for o in outs if same(o["path"], o["md5"])}
    return current


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise KorolError(f"git {' '.join(args[:2])} in {repo}: {done.stderr.strip().splitlines()[-1:]}")
    return done.stdout


def experiment_metrics(repo: Path, names: Mapping[int, str], into: Path, metrics: str = "metrics",
                       missing_ok: bool = False) -> dict[int, Path]:
    """Extract ``metrics/`` and ``params.yaml`` of each seed's DVC experiment (the newest of that
    name) into ``into/<name>/`` and return ``{seed: its metrics folder}``; an experiment not found is an error, or with
    ``missing_ok`` left out."""
    refs: dict[str, tuple[int, str]] = {}
    listing = _git(repo, "for-each-ref", "refs/exps", "--format=%(refname) %(objectname) %(committerdate:unix)")
    for line in listing.splitlines():
        ref, sha, when = line.split()
        name = ref.rsplit("/", 1)[-1]
        if name not in refs or int(when) > refs[name][0]:
            refs[name] = (int(when), sha)
    absent = [n for n in names.values() if n not in refs]
    if missing_ok:
        names = {seed: n for seed, n in names.items() if n in refs}
    elif absent:
        raise KorolError(f"no DVC experiment named {', '.join(absent)} in {repo} (dvc exp list shows "
                         "what there is; korol-stage profile makes them)")
    out = {}
    for seed, name in names.items():
        folder = into / name
        folder.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", refs[name][1], metrics,
                                  "params.yaml"], capture_output=True)  # its params: what it ran
        if archive.returncode != 0:
            raise KorolError(f"experiment {name} has no {metrics}/ in its commit")
        with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
            tar.extractall(folder, filter="data")
        out[seed] = folder / metrics
    return out
