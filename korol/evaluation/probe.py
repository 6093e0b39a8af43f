"""Linear probe: how much of the ground-truth object state a learned object feature carries.

A ridge regression from the feature (standardised with the training frames' mean and std, plus a
bias) to each ground-truth object-state dimension is fitted on the frames of the training
episodes and scored on the frames of the held-out (validation) episodes (every frame, or every
``evaluate.probe_frame_every``-th of each episode, its first included):

    W = argmin_W  (1/N) ||Y - [X 1] W||^2 + ridge ||W_x||^2,
    R^2_d = 1 - sum_t (y_td - yhat_td)^2 / sum_t (y_td - mean_t y_td)^2   (held-out frames).

R^2 = 1: the dimension is a linear function of the feature; <= 0: the feature says nothing a
constant would not. Dimensions that do not vary over the held-out frames (e.g. a fixed target)
get no score. The same probe on the *untrained* encoder (the training run's own initialisation)
says what training added.

An encoder that ends in spatial soft-argmax keypoints (``pool: keypoints``) is probed twice: its
object feature (what the Koopman lift reads) and its keypoint layer (``layer="keypoints"``, the
head's input: each keypoint's x, y and depth). The two differ by the head, a learned map from the
keypoints to the few feature dimensions the rollout loss asks for: the keypoint probe says where
the encoder found the object, the feature probe what of it the lift is given.

``demo_first_frames`` is the same probe on the episodes' first frames alone (fitted on the training
demos', scored on the held-out demos'): the frame a plan is made from, on the store's demos.

``first_frame_probe`` asks what a plan is made from on evaluation cases: the feature of the *first* frame of unseen
evaluation cases (the same case seeds and distribution evaluate runs), against the object state
that defines each case (the door's position, the relocation target). Its R^2 is cross-validated
over the cases (fold k holds the cases i with i % folds == k; every case is predicted by a probe
that did not see it), so it needs no training demos and is not limited by how few they are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from korol.data.dct import model_input
from korol.data.store import Store
from korol.errors import KorolError
from korol.models.encoder import ObjectEncoder

__all__ = ["ProbeResult", "Prober", "case_frames", "encode_episodes", "encode_frames", "encode_layers", "first_frame_probe",
           "linear_probe", "probe_variants"]


@dataclass
class ProbeResult:
    """R^2 per object-state dimension on the held-out frames (None: the dimension is constant)."""

    r2: list[float | None]
    names: list[str]

    @property
    def mean_r2(self) -> float | None:
        """Mean R^2 over the dimensions that have one."""
        values = [v for v in self.r2 if v is not None]
        return float(np.mean(values)) if values else None

    def as_dict(self) -> dict[str, object]:
        return {"mean_r2": self.mean_r2, "r2": dict(zip(self.names, self.r2))}


def linear_probe(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray,
                 test_y: np.ndarray, ridge: float = 1e-3,
                 names: Sequence[str] | None = None) -> ProbeResult:
    """Fit the ridge probe on (train_x (N, m), train_y (N, d)); return R^2 on the test frames."""
    train_x, train_y = np.asarray(train_x, np.float64), np.asarray(train_y, np.float64)
    test_x, test_y = np.asarray(test_x, np.float64), np.asarray(test_y, np.float64)
    if len(train_x) < 2 or len(test_x) < 2:
        raise KorolError("the linear probe needs at least 2 training and 2 held-out frames")
    if not (np.all(np.isfinite(train_x)) and np.all(np.isfinite(test_x))):
        raise KorolError("the object features hold non-finite values: the encoder diverged")
    return _score(test_y, _fit_predict(train_x, train_y, test_x, ridge), names)


def _fit_predict(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, ridge: float) -> np.ndarray:
    """The ridge probe's predictions of ``test_x`` (standardised by the training rows, a bias)."""
    mean, std = train_x.mean(0), train_x.std(0)
    std = np.where(std > 1e-12, std, 1.0)

    def design(x: np.ndarray) -> np.ndarray:
        return np.hstack([(x - mean) / std, np.ones((len(x), 1))])

    X = design(train_x)
    reg = ridge * np.eye(X.shape[1])
    reg[-1, -1] = 0.0  # the bias is not shrunk
    W = np.linalg.solve(X.T @ X / len(X) + reg, X.T @ train_y / len(X))
    return design(test_x) @ W


def _score(test_y: np.ndarray, pred: np.ndarray, names: Sequence[str] | None) -> ProbeResult:
    """R^2 of each dimension of ``pred`` against ``test_y`` (None where ``test_y`` is constant)."""
    sst = ((test_y - test_y.mean(0)) ** 2).sum(0)
    sse = ((test_y - pred) ** 2).sum(0)
    scale = np.maximum(np.abs(test_y).max(0), 1.0)
    r2 = [None if sst[d] <= 1e-12 * scale[d] ** 2 * len(test_y) else float(1.0 - sse[d] / sst[d])
          for d in range(test_y.shape[1])]
    names = list(names) if names else [f"dim{d}" for d in range(test_y.shape[1])]
    return ProbeResult(r2, names)


def encode_episodes(encoder: ObjectEncoder, store: Store, episodes: Sequence[int],
                    with_dct: bool, batch: int = 64, layer: str = "feature",
                    every: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Return the features (T, m) of every ``every``-th frame of ``episodes`` (each episode's
    first frame included) and their object states (T, d).

    ``layer="keypoints"``: the keypoint layer (T, K * 2 or 3) of a ``pool: keypoints`` encoder
    instead of its feature."""
    encoded, objects, _ = encode_layers(encoder, store, episodes, with_dct, (layer,), batch, every)
    return encoded[layer], objects


@torch.no_grad()
def encode_layers(encoder: ObjectEncoder, store: Store, episodes: Sequence[int], with_dct: bool,
                  layers: Sequence[str] = ("feature",), batch: int = 64,
                  every: int = 1) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Encode every ``every``-th frame of ``episodes`` once for all of ``layers`` (``feature``,
    ``keypoints``): ``({layer: (T, m)}, object states (T, d), each episode's first row (E,))``."""
    for layer in layers:
        if layer not in ("feature", "keypoints"):
            raise KorolError(f"probe layer {layer!r}: expected feature or keypoints")
        if layer == "keypoints" and encoder.keypoints is None:
            raise KorolError("the keypoint probe needs an encoder with pool: keypoints")
    if every < 1:
        raise KorolError(f"probe frame stride {every}: expected 1 or more (every frame: 1)")
    encoder.eval()
    out: dict[str, list[np.ndarray]] = {layer: [] for layer in layers}
    objects, starts, row = [], [], 0
    for e in episodes:
        rgbd = store.episode(int(e), "rgbd")[::every]
        dct = store.episode(int(e), "dct")[::every] if with_dct else None
        goal = store.episode(int(e), "goal")[::every]  # (T, 0) for tasks without one
        wanted = int(encoder.config.get("goal_dim", goal.shape[1]))
        if wanted > goal.shape[1]:  # a multi-task encoder: zeros where this task has no goal
            goal = np.pad(goal, ((0, 0), (0, wanted - goal.shape[1])))
        for start in range(0, len(rgbd), batch):
            sl = slice(start, start + batch)
            image = torch.from_numpy(model_input(rgbd[sl], dct[sl] if dct is not None else None,
                                                 with_dct=with_dct))
            pooled = encoder.pool(encoder.feature_map(image), image)
            if "keypoints" in out:
                out["keypoints"].append(pooled.double().numpy())
            if "feature" in out:
                g = torch.from_numpy(np.asarray(goal[sl], np.float32)) if goal.shape[1] else None
                out["feature"].append(encoder.from_pooled(pooled, g).double().numpy())
        objects.append(store.episode(int(e), "object_state")[::every])
        starts.append(row)
        row += len(rgbd)
    return ({layer: np.concatenate(v) for layer, v in out.items()},
            np.concatenate(objects).astype(np.float64), np.asarray(starts, int))


def first_frame_probe(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3, folds: int = 5,
                      names: Sequence[str] | None = None) -> ProbeResult:
    """Cross-validated R^2 of the ridge probe from the first-frame features ``x`` (N, m) of N
    cases to their object states ``y`` (N, d): fold k is the cases i with i % folds == k, each
    predicted by the probe fitted on the other folds."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if folds < 2 or len(x) < 2 * folds:
        raise KorolError(f"the first-frame probe needs at least {2 * max(folds, 2)} cases for {folds} folds, "
                         f"got {len(x)}; evaluate more cases (--cases)")
    if not np.all(np.isfinite(x)):
        raise KorolError("the object features hold non-finite values: the encoder diverged")
    fold = np.arange(len(x)) % folds
    pred = np.empty_like(y)
    for k in range(folds):
        pred[fold == k] = _fit_predict(x[fold != k], y[fold != k], x[fold == k], ridge)
    return _score(y, pred, names)


def case_frames(spec, distribution: str, seeds: Sequence[int], image_size: int,
                depth_clip: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the first frame (N, 4, H, W) uint8, goal (N, g) and object state (N, d) of each
    case seed of ``distribution``, as evaluate resets and renders them."""
    from korol.data.store import rgbd_from_render

    env = spec.make_env(image_size=image_size, distribution=distribution)
    frames, goals, objects = [], [], []
    for seed in seeds:
        env.reset(int(seed))
        rgb, depth = env.render()
        frames.append(rgbd_from_render(rgb, depth, depth_clip))
        goals.append(np.asarray(env.goal(), np.float32).reshape(-1))
        objects.append(np.asarray(env.object_state(), np.float64))
    return np.stack(frames), np.stack(goals), np.stack(objects)


@torch.no_grad()
def encode_frames(encoder: ObjectEncoder, rgbd: np.ndarray, goal: np.ndarray, with_dct: bool,
                  batch: int = 64) -> np.ndarray:
    """Return the features (N, m) of live frames ``rgbd`` (N, 4, H, W) uint8 with goals (N, g)."""
    encoder.eval()
    wanted = int(encoder.config.get("goal_dim", goal.shape[1]))
    if wanted > goal.shape[1]:  # a multi-task encoder: zeros where this task has no goal
        goal = np.pad(goal, ((0, 0), (0, wanted - goal.shape[1])))
    out = []
    for start in range(0, len(rgbd), batch):
        sl = slice(start, start + batch)
        g = torch.from_numpy(np.asarray(goal[sl], np.float32)) if goal.shape[1] else None
        out.append(encoder(torch.from_numpy(model_input(rgbd[sl], with_dct=with_dct)), g).double().numpy())
    return np.concatenate(out)


class Prober:
    """What ``korol-stage probe`` computes for each variant with a learned image encoder, on one
    store: the feature probe of the trained and the untrained encoder (the training run's own
    initialisation: its settings and seed), the keypoint layer's too for a keypoint encoder, and
    with ``case_seeds`` the first-frame probe on those evaluation cases of ``distribution``.
    Variants whose encoders start alike (the same settings and seed) share one untrained probe."""

    def __init__(self, spec, store: Store, ridge: float, case_seeds: Sequence[int] = (),
                 distribution: str = "env", every: int = 1) -> None:
        self.spec, self.store, self.ridge = spec, store, ridge
        self.case_seeds, self.distribution, self.every = list(case_seeds), distribution, every
        self._untrained: dict[str, dict] = {}  # the untrained probes, by _initial_key
        self._initial: dict[str, ObjectEncoder] = {}  # the untrained encoders, by _initial_key
        self._frames: dict[tuple[int, float], tuple] = {}  # (image size, depth clip) -> the cases' first frames

    def probe(self, encoder: ObjectEncoder, with_dct: bool) -> dict[str, dict]:
        """The probes of ``encoder`` on the store's episodes, each frame encoded once:
        ``feature`` (fitted on every ``every``-th frame of the training episodes, scored on those
        of the held-out ones), ``keypoints`` (the same for the keypoint layer of a keypoint
        encoder) and ``demo_first_frames`` (the feature of the episodes' first frames only: fitted
        on the training demos', scored on the held-out demos'; what a plan is made from; None with
        fewer than 2 of either)."""
        s, names = self.store, self.spec.object_state_names
        layers = ("feature", "keypoints") if encoder.keypoints is not None else ("feature",)
        train, train_y, train_first = encode_layers(encoder, s, s.train_episodes, with_dct, layers, every=self.every)
        val, val_y, val_first = encode_layers(encoder, s, s.val_episodes, with_dct, layers, every=self.every)
        out = {layer: linear_probe(train[layer], train_y, val[layer], val_y, self.ridge, names=names).as_dict()
               for layer in layers}
        out["demo_first_frames"] = None  # a store of fewer than 2 training or held-out demos has none
        if min(len(train_first), len(val_first)) >= 2:
            out["demo_first_frames"] = linear_probe(train["feature"][train_first], train_y[train_first],
                                                    val["feature"][val_first], val_y[val_first], self.ridge,
                                                    names=names).as_dict()
        return out

    def initial_encoder(self, payload: dict, trained: ObjectEncoder) -> ObjectEncoder:
        """The encoder the training run of ``payload`` started from (built once per settings and
        seed of a single-task model)."""
        key = _initial_key(payload)
        if key in self._initial:
            return self._initial[key]
        torch.manual_seed(int(payload["seed"]))
        if key is None:  # a multi-task model, built for the union of the tasks: its sizes, its input scaling
            untrained = ObjectEncoder(**payload["encoder_config"])
            untrained.set_normalisation(trained.input_mean.clone(), trained.input_std.clone())
            return untrained
        from korol.models.build import build_encoder
        from korol.models.settings import EncoderSettings

        self._initial[key] = build_encoder(EncoderSettings(**payload["settings"]["encoder"]), self.store)
        return self._initial[key]

    def variant(self, payload: dict, trained: ObjectEncoder, with_dct: bool) -> dict:
        """``{"method", "trained", "untrained", "demo_first_frames"[, "keypoints"]}`` of one
        variant's checkpoint (``Prober.probe``'s probes, trained and untrained)."""
        key = _initial_key(payload)
        if key is None or key not in self._untrained:
            initial = self.probe(self.initial_encoder(payload, trained), with_dct)
            if key is not None:
                self._untrained[key] = initial
        else:
            initial = self._untrained[key]
        now = self.probe(trained, with_dct)
        res = {"method": payload["method"], "trained": now["feature"], "untrained": initial["feature"],
               "demo_first_frames": {"trained": now["demo_first_frames"], "untrained": initial["demo_first_frames"]}}
        if "keypoints" in now:  # where the keypoints found the object, before the head
            res["keypoints"] = {"trained": now["keypoints"], "untrained": initial["keypoints"]}
        return res

    def first_frames(self, payload: dict, trained: ObjectEncoder, with_dct: bool, image) -> dict:
        """The first-frame probe of the trained [and, for a single-task model, the untrained]
        encoder on the evaluation cases (``case_seeds``), rendered at the agent's image size."""
        key = (image.size, image.depth_clip)
        if key not in self._frames:
            self._frames[key] = case_frames(self.spec, self.distribution, self.case_seeds, image.size, image.depth_clip)
        rgbd, goal, objects = self._frames[key]

        def of(encoder: ObjectEncoder) -> dict:
            return first_frame_probe(encode_frames(encoder, rgbd, goal, with_dct), objects, self.ridge,
                                     names=self.spec.object_state_names).as_dict()

        first = {"trained": of(trained)}
        if "multi_task" not in payload:
            first["untrained"] = of(self.initial_encoder(payload, trained))
        return first


def _initial_key(payload: dict) -> str | None:
    """What a single-task model's initial encoder is made of (its settings and seed); None for a
    multi-task model, whose initial encoder is built from its own checkpoint."""
    import json

    if "multi_task" in payload:
        return None
    return json.dumps([payload["settings"]["encoder"], int(payload["seed"])], sort_keys=True)


def probe_variants(p: Any, spec, store: Store, variants: Sequence[tuple[str, Any, dict]], first_frames: int = 0,
                   distribution: str = "env", track: bool = True) -> tuple[dict[str, Any], list[str]]:
    """What ``korol-stage probe`` writes for ``variants`` (``(name, agent, payload)`` of each
    checkpoint with a learned image encoder): probe.json's content and one summary per variant,
    each variant's probe logged to the tracker (``track``)."""
    from korol.tracking import make_tracker

    ridge, every = p.evaluate.probe_ridge, p.evaluate.probe_frame_every
    seeds = range(p.evaluate.first_seed, p.evaluate.first_seed + first_frames)
    prober = Prober(spec, store, ridge, seeds, distribution, every)
    results: dict[str, Any] = {"task": spec.name, "ridge": ridge, "frame_every": every,
                               "train_episodes": len(store.train_episodes),
                               "val_episodes": len(store.val_episodes), "variants": {}}
    if first_frames:
        results["first_frames"] = {"distribution": distribution, "cases": first_frames, "folds": 5,
                                   "first_seed": p.evaluate.first_seed, "variants": {}}
    lines = []
    for name, agent, payload in variants:
        trained, with_dct = agent.feature_encoder()
        res = results["variants"][name] = prober.variant(payload, trained, with_dct)
        if first_frames:
            first = results["first_frames"]["variants"][name] = prober.first_frames(payload, trained, with_dct,
                                                                                     agent.image)
            lines.append(f"{name} first frames of {first_frames} {distribution} cases {_mean(first['trained'])} "
                         f"(untrained {_mean(first.get('untrained'))})")
        with make_tracker(spec.name, f"probe-{name}", enabled=track, stage="probe", method=name) as tracker:
            tracker.log_params({"probe_ridge": ridge, "task": spec.name, "method": name})
            tracker.log_metrics({f"probe_r2_{k}": res[k]["mean_r2"] for k in ("trained", "untrained")
                                 if res[k]["mean_r2"] is not None})
        lines.append(f"{name} trained {_mean(res['trained'])}, untrained {_mean(res['untrained'])}" + (
            f" (keypoints {_mean(res['keypoints']['trained'])}, untrained {_mean(res['keypoints']['untrained'])})"
            if "keypoints" in res else ""))
    return results, lines


def _mean(probe: dict | None) -> str:
    """A probe's mean R^2, two decimals ("-" without one)."""
    v = (probe or {}).get("mean_r2")
    return "-" if v is None else f"{v:.2f}"
