"""Episode recordings for the rerun viewer (``korol-stage view``): one demo or evaluation
episode with, on one ``step`` timeline,

* ``camera/rgb`` and ``camera/depth`` (metres): the task camera's frames;
* ``camera/cam``: the CAM overlay of the learned object features (image methods; one colour
  scale for the whole episode, as ``korol.viz.cam`` draws it);
* ``robot_state/executed/<joint>`` and, for an evaluation, ``robot_state/planned/<joint>``:
  the executed and the planned trajectory (the first plan: the whole plan of an open-loop run);
* ``object_state/<name>`` (ground truth), ``feature/<k>`` (the learned object feature, image
  methods), ``measure/<name>`` (the task's measures, e.g. the door's hinge angle);
* ``episode``: a text document saying what the recording is and whether it succeeded.

Open it with ``rerun <file>.rrd`` (the ``rerun`` command comes with rerun-sdk).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from korol.errors import KorolError

__all__ = ["ViewEpisode", "demo_episode", "evaluation_episode", "read_recording", "write_recording"]


@dataclass
class ViewEpisode:
    """What a recording shows; arrays over the T+1 states of one episode."""

    title: str
    rgb: np.ndarray  # (T+1, H, W, 3) uint8
    depth: np.ndarray  # (T+1, H, W) float32, metres
    robot_state: np.ndarray  # (T+1, n) executed
    robot_names: Sequence[str]
    object_state: np.ndarray  # (T+1, m) ground truth
    object_names: Sequence[str]
    measures: Mapping[str, np.ndarray] = field(default_factory=dict)  # name -> (T+1,)
    plan: np.ndarray | None = None  # (T'+1, n) planned
    features: np.ndarray | None = None  # (T+1, k) learned object feature
    cam_overlays: np.ndarray | None = None  # (T+1, S, S, 3) uint8
    success: bool | None = None


def write_recording(episode: ViewEpisode, out: str | Path) -> Path:
    """Write ``episode`` as a rerun recording (``.rrd``) at ``out``, atomically."""
    import rerun as rr

    from korol.atomic import atomic_file

    out = Path(out)
    if out.suffix != ".rrd":
        raise KorolError(f"{out}: a rerun recording is a .rrd file; pass --out <name>.rrd")
    with atomic_file(out) as tmp:
        rec = rr.RecordingStream("korol", recording_id=episode.title)
        rec.save(str(tmp))
        outcome = {None: "", True: " (success)", False: " (failure)"}[episode.success]
        rec.log("episode", rr.TextDocument(f"{episode.title}{outcome}"), static=True)
        for t in range(len(episode.rgb)):
            rec.set_time("step", sequence=t)
            rec.log("camera/rgb", rr.Image(episode.rgb[t]))
            rec.log("camera/depth", rr.DepthImage(episode.depth[t], meter=1.0))
            if episode.cam_overlays is not None:
                rec.log("camera/cam", rr.Image(episode.cam_overlays[t]))
            _scalars(rec, "robot_state/executed", episode.robot_names, episode.robot_state[t])
            if episode.plan is not None and t < len(episode.plan):
                _scalars(rec, "robot_state/planned", episode.robot_names, episode.plan[t])
            _scalars(rec, "object_state", episode.object_names, episode.object_state[t])
            if episode.features is not None:
                _scalars(rec, "feature", [str(k) for k in range(episode.features.shape[1])], episode.features[t])
            for name, values in episode.measures.items():
                if t < len(values):
                    rec.log(f"measure/{name}", rr.Scalars([float(values[t])]))
        rec.flush()
        rec.disconnect()
    return out


def _scalars(rec: Any, prefix: str, names: Sequence[str], values: np.ndarray) -> None:
    import rerun as rr

    for name, value in zip(names, values):
        rec.log(f"{prefix}/{name}", rr.Scalars([float(value)]))


def read_recording(path: str | Path) -> dict[str, int]:
    """Return ``{entity path: rows}`` of a recording (what a viewer would show), read back with
    rerun's own reader."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().collect().stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def _names(spec: Any, kind: str, size: int) -> list[str]:
    names = list(getattr(spec, f"{kind}_names", ()) or ())
    return names if len(names) == size else [str(k) for k in range(size)]


def _features_and_cams(agent: Any, rgbd: np.ndarray, goal: np.ndarray | None,
                       rgb: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The learned feature and the CAM overlays of frames ``rgbd`` (T, 4, H, W) uint8."""
    found = agent.feature_encoder()
    if found is None:
        return None, None
    from korol.data.dct import model_input
    from korol.viz.cam import episode_cams, episode_overlays

    encoder, with_dct = found
    use_goal = goal if encoder.harmonic is not None and goal is not None and goal.shape[1] else None
    cams, features = episode_cams(encoder, model_input(rgbd, with_dct=with_dct), use_goal)
    return features, np.stack(episode_overlays(rgb, cams))


def demo_episode(task: str, src: str | Path, index: int, agent: Any = None) -> ViewEpisode:
    """Return episode ``index`` of a demo folder (its ``index``-th file) or a store; with an
    ``agent`` that has an image encoder, its features and CAMs of the frames too."""
    from korol.data.episodes import read_episode
    from korol.data.store import is_korol_store, open_store, rgbd_from_mm
    from korol.tasks import get_task

    spec = get_task(task)
    src = Path(src)
    if src.is_dir() and is_korol_store(src):
        store = open_store(src, task=task)
        if not 0 <= index < store.n_episodes:
            raise KorolError(f"--episode {index}: {src} has episodes 0..{store.n_episodes - 1}")
        rgbd = store.episode(index, "rgbd")
        rgb, depth = np.ascontiguousarray(rgbd[:, :3].transpose(0, 2, 3, 1)), store.depth_metres(rgbd)
        robot, objects = store.episode(index, "robot_state"), store.episode(index, "object_state")
        goal, measures, success = store.episode(index, "goal"), {}, True
        title = f"{task} store {src.name} episode {index} (seed {int(store.episode_seeds[index])})"
    else:
        files = sorted(src.glob("episode_*.npz")) if src.is_dir() else []
        if not files:
            raise KorolError(f"{src}: neither a korol store nor a folder of episode files")
        if not 0 <= index < len(files):
            raise KorolError(f"--episode {index}: {src} has episodes 0..{len(files) - 1}")
        ep = read_episode(files[index])
        rgb, depth, robot, objects, goal = ep.rgb, ep.depth, ep.robot_state, ep.object_state, ep.goal
        measures, success = ep.measures, ep.success
        title = f"{task} demo {files[index].name} (seed {ep.seed})"
        rgbd = None
    features = cams = None
    if agent is not None and agent.image is not None:
        if rgbd is None:  # the encoder's input as the store would hold it
            rgbd = rgbd_from_mm(ep.rgb, ep.depth_mm, agent.image.depth_clip)
        features, cams = _features_and_cams(agent, rgbd, goal, rgb)
    return ViewEpisode(title, rgb, np.asarray(depth, np.float32), robot, _names(spec, "robot_state", robot.shape[1]),
                       objects, _names(spec, "object_state", objects.shape[1]), measures,
                       features=features, cam_overlays=cams, success=success)


def evaluation_episode(task: str, variant: str, model: str | Path, controller: str | Path | None,
                       seed: int, *, distribution: str, controller_state: str, image_size: int,
                       replan_every: int = 0, horizon: int | None = None,
                       agent: Mapping[str, Any] | None = None, perturb: bool = False) -> ViewEpisode:
    """Run one evaluation case of a trained variant, as ``korol-stage evaluate`` does, and
    return what it did: frames, executed and planned states, features and CAMs (``perturb``:
    with the case's disturbance, named in the title)."""
    from korol.tasks.disturbance import case_disturbance
    from korol.data.store import rgbd_from_render
    from korol.evaluation.evaluate import CaseRunner, EvalConfig
    from korol.rollout.execute import RecordingEnv, run_episode

    runner = CaseRunner(EvalConfig(task=task, method=variant, model=str(model),
                                   controller=str(controller) if controller else None,
                                   controller_state=controller_state, image_size=image_size,
                                   horizon=horizon, replan_every=replan_every, distribution=distribution,
                                   agent=agent))
    spec, agent = runner.spec, runner.agent
    try:
        tape = RecordingEnv(runner.env)
        episode = run_episode(tape, seed, agent, horizon or spec.horizon, replan_every,
                              controller=runner.controller,
                              disturbance=case_disturbance(seed, horizon or spec.horizon) if perturb else None)
        success = bool(runner.env.success(episode.history))
    finally:
        runner.close()
    rows = {k: np.asarray(v) for k, v in tape.rows.items()}
    features = cams = None
    if agent.feature_encoder() is not None:
        rgbd = np.stack([rgbd_from_render(r, d, agent.image.depth_clip) for r, d in zip(rows["rgb"], rows["depth"])])
        features, cams = _features_and_cams(agent, rgbd, rows["goal"], rows["rgb"])
    mode = "open loop" if not replan_every else f"re-planning every {replan_every} steps"
    if episode.disturbance is not None:
        moved = episode.disturbance
        mode += (f"; {runner.env.disturbance.moves} moved by "
                 f"({', '.join(f'{o:+.3f}' for o in moved.offset)}) at step {moved.step}")
    return ViewEpisode(
        f"{task} {variant} case {seed} ({distribution} distribution, {mode})",
        rows["rgb"], rows["depth"].astype(np.float32), rows["robot_state"],
        _names(spec, "robot_state", rows["robot_state"].shape[1]), rows["object_state"],
        _names(spec, "object_state", rows["object_state"].shape[1]),
        {k.split("/", 1)[1]: v for k, v in rows.items() if k.startswith("measure/")},
        plan=np.asarray(episode.first_chunk), features=features, cam_overlays=cams, success=success,
    )


def evaluation_case(p: Any, task: str, method: str, model: Path, controller: Path, case: int,
                    distribution: str | None = None, closed_loop: bool = False) -> Any:
    """Evaluation case ``case`` (seed ``evaluate.first_seed + case``) of ``method`` as
    ``korol-stage evaluate`` runs it (the same checks of the case seed, controller and settings),
    recorded for the viewer."""
    from korol.errors import KorolError
    from korol.evaluation.evaluate import check_case_seeds
    from korol.evaluation.variant import run_settings
    from korol.tasks import get_task

    spec = get_task(task)
    if case < 0:
        raise KorolError(f"--case {case}: expected 0 or more")
    if spec.actuation == "inverse_dynamics" and not controller.is_file():
        raise KorolError(f"{controller}: controller not found (run korol-stage train-controller --task {task})")
    cfg = p.evaluate
    check_case_seeds([cfg.first_seed + case],  # as evaluate refuses them
                     (model, "model checkpoint", f"run korol-stage train --task {task} --method {method}"),
                     (controller if spec.actuation == "inverse_dynamics" else None, "controller",
                      f"run korol-stage train-controller --task {task}"))
    replan, controller_state, agent_settings = run_settings(p, method, task, closed_loop)  # as evaluate does
    return evaluation_episode(
        task, method, model, controller if spec.actuation == "inverse_dynamics" else None,
        cfg.first_seed + case, distribution=distribution or cfg.distributions[0],
        controller_state=controller_state, agent=agent_settings, image_size=p.generate_demos.image_size,
        replan_every=replan, horizon=cfg.horizon, perturb=cfg.perturb)

