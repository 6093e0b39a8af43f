"""The public DAPG expert policies (hand_dapg, Rajeswaran et al. 2018), loaded without mjrl.

The original pickles name ``mjrl`` and old-torch classes. They are read with an allowlisted
unpickler: every global the file names must be in ``ALLOWED_GLOBALS``, where each maps to a safe
stand-in (attribute records for the mjrl and torch module classes, a restricted ``getattr`` that
resolves only activation names, and ``torch.load(..., weights_only=True)`` for the nested storage
bytes). Anything else is refused with an error naming it, before it could run. The policy runs
in numpy: ``a = out_scale * MLP((obs - in_shift) / (in_scale + 1e-8)) + out_shift``, the
deterministic (mean) action, which the env clips to [-1, 1].

Where the files come from (``resolve_policy_path``): a folder given in params
(``generate_demos.expert_dir``) or ``$KOROL_DAPG_DIR``; otherwise the pinned upstream URL is
fetched into ``~/.cache/korol/dapg`` (or ``$KOROL_CACHE``) and its sha256 checked.
"""

from __future__ import annotations

import collections
import hashlib
import io
import os
import pickle
import shutil
import tempfile
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from korol.errors import KorolError

__all__ = [
    "ALLOWED_GLOBALS",
    "DapgPolicy",
    "KNOWN_SHA256",
    "UPSTREAM_URL",
    "fetch_policy",
    "load_policy",
    "resolve_policy_path",
]

# Task name in korol -> file stem upstream.
POLICY_FILES = {"door": "door-v0", "tool": "hammer-v0", "relocation": "relocate-v0",
                "reorientation": "pen-v0"}
KNOWN_SHA256 = {
    "door-v0.pickle": "288dd2131b905e40852d9eb032595bb9b3aa90b0502e9341e6b0e128b803478f",
    "hammer-v0.pickle": "14c6b603af09acf87247f8b45d58f9671790d8e4ca0c48c8db5e1f7c98126ef4",
    "pen-v0.pickle": "061dba4907a76b83139ae5a8d0809faa9774dd028d12ce869036b620bd728740",
    "relocate-v0.pickle": "41432c3125c97a8eb101d5d482f062b1f9bb72239a3abccae7428ef0e66413fc",
}
UPSTREAM_URL = ("https://github.com/aravindr93/hand_dapg/raw/"
                "77a94718bc03c091c41e0536eea9f288f34dfe0d/dapg/policies/{file}")


class _Record:
    """Stand-in for a pickled class instance: keeps its attributes, runs nothing."""

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, dict):
            self.__dict__.update(state)
        else:
            self.__dict__["_state"] = state


class _VariableFunctions:
    """Stand-in for ``torch._C._VariableFunctions``: only named activations resolve."""


_ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


def _restricted_getattr(obj: Any, name: str) -> Any:
    if obj is _VariableFunctions and name in _ACTIVATIONS:
        return _ACTIVATIONS[name]
    raise pickle.UnpicklingError(f"refused getattr({obj!r}, {name!r}) in a DAPG pickle")


def _load_storage_bytes(data: bytes) -> Any:
    import torch

    return torch.load(io.BytesIO(data), weights_only=True)


def _rebuild_tensor_v2(*args: Any) -> Any:
    import torch._utils

    return torch._utils._rebuild_tensor_v2(*args)


def _rebuild_parameter(data: Any, requires_grad: bool, backward_hooks: Any) -> Any:
    return data  # a plain tensor is all the numpy forward needs


def _numpy_global(name: str) -> Any:
    import numpy.core.multiarray as multiarray

    return {"_reconstruct": multiarray._reconstruct, "scalar": multiarray.scalar}[name]


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("mjrl.policies.gaussian_mlp", "MLP"): _Record,
    ("mjrl.utils.fc_network", "FCNetwork"): _Record,
    ("torch.nn.modules.linear", "Linear"): _Record,
    ("torch.nn.modules.container", "ModuleList"): _Record,
    ("torch.nn.backends.thnn", "_get_thnn_function_backend"): lambda: None,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch.storage", "_load_from_bytes"): _load_storage_bytes,
    ("torch._C", "_VariableFunctions"): _VariableFunctions,
    ("builtins", "getattr"): _restricted_getattr,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("numpy.core.multiarray", "_reconstruct"): lambda *a: _numpy_global("_reconstruct")(*a),
    ("numpy.core.multiarray", "scalar"): lambda *a: _numpy_global("scalar")(*a),
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
}


class _AllowlistUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"refused global {module}.{name}: not in the DAPG allowlist"
            ) from None


def _to_numpy(t: Any) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float64) if hasattr(t, "detach") else np.asarray(t, dtype=np.float64)


@dataclass(frozen=True)
class DapgPolicy:
    """The deterministic DAPG policy: obs (obs_dim,) -> action (act_dim,), in numpy float64."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    in_shift: np.ndarray
    in_scale: np.ndarray
    out_shift: np.ndarray
    out_scale: np.ndarray
    activation: str

    @property
    def obs_dim(self) -> int:
        return self.weights[0].shape[1]

    @property
    def act_dim(self) -> int:
        return self.weights[-1].shape[0]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"DAPG policy expects {self.obs_dim} observations, got {obs.shape[-1]}")
        h = (obs - self.in_shift) / (self.in_scale + 1e-8)
        act = _ACTIVATIONS[self.activation]
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w.T + b
            if k < len(self.weights) - 1:
                h = act(h)
        return h * self.out_scale + self.out_shift


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_policy(path: str | Path, check_sha256: bool = True) -> DapgPolicy:
    """Return the deterministic policy of a hand_dapg pickle, refusing unknown globals.

    With ``check_sha256`` a file whose sha256 is not the published one for its name is refused
    (pass ``check_sha256=False`` to load a policy of your own in the same format).
    """
    path = Path(path)
    if not path.is_file():
        raise KorolError(f"DAPG policy file not found: {path}")
    if check_sha256:
        expected = KNOWN_SHA256.get(path.name)
        actual = _sha256(path)
        if expected is None:
            raise KorolError(f"{path}: not a known DAPG file name (known: {', '.join(KNOWN_SHA256)})")
        if actual != expected:
            raise KorolError(
                f"{path}: sha256 {actual} differs from the published {expected}; "
                "the file is not the upstream policy (re-fetch it, or pass check_sha256=False)"
            )
    try:
        with path.open("rb") as f:
            policy = _AllowlistUnpickler(f).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError) as exc:
        raise KorolError(f"{path}: cannot load as a DAPG policy: {exc}") from None
    try:
        net = policy.model
        layers = net._modules["fc_layers"]._modules
        linears = [layers[k]._parameters for k in sorted(layers, key=int)]
        activation = net.nonlinearity
        if activation not in _ACTIVATIONS.values():
            raise AttributeError("nonlinearity")
        name = next(k for k, v in _ACTIVATIONS.items() if v is activation)
        return DapgPolicy(
            weights=tuple(_to_numpy(p["weight"]) for p in linears),
            biases=tuple(_to_numpy(p["bias"]) for p in linears),
            in_shift=_to_numpy(net.in_shift), in_scale=_to_numpy(net.in_scale),
            out_shift=_to_numpy(net.out_shift), out_scale=_to_numpy(net.out_scale),
            activation=name,
        )
    except (AttributeError, KeyError, TypeError) as exc:
        raise KorolError(f"{path}: unpickled, but not an mjrl Gaussian MLP policy ({exc})") from None


def fetch_policy(file: str, cache_dir: Path, url: str | None = None) -> Path:
    """Download ``file`` from the pinned upstream (or ``url``) into ``cache_dir``, sha256-checked."""
    target = cache_dir / file
    if target.is_file() and _sha256(target) == KNOWN_SHA256.get(file):
        return target
    url = url or UPSTREAM_URL.format(file=file)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=cache_dir, delete=False, suffix=".part") as tmp:
        try:
            with urllib.request.urlopen(url, timeout=60) as response:
                shutil.copyfileobj(response, tmp)
        except OSError as exc:
            os.unlink(tmp.name)
            raise KorolError(
                f"cannot fetch {url} ({exc}); set KOROL_DAPG_DIR or generate_demos.expert_dir "
                "to a folder holding the DAPG pickles"
            ) from None
    tmp_path = Path(tmp.name)
    actual = _sha256(tmp_path)
    if actual != KNOWN_SHA256.get(file):
        tmp_path.unlink()
        raise KorolError(f"{url}: sha256 {actual} differs from the published {KNOWN_SHA256.get(file)}")
    os.replace(tmp_path, target)
    return target


def resolve_policy_path(task: str, expert_dir: str | Path | None = None) -> Path:
    """Return the local pickle of a task's DAPG expert: params folder, $KOROL_DAPG_DIR, or fetch."""
    if task not in POLICY_FILES:
        raise KorolError(f"no DAPG expert for task {task!r} (DAPG covers: {', '.join(POLICY_FILES)})")
    file = POLICY_FILES[task] + ".pickle"
    folder = expert_dir or os.environ.get("KOROL_DAPG_DIR")
    if folder:
        path = Path(folder) / file
        if not path.is_file():
            raise KorolError(f"{path} not found (expert folder from "
                             f"{'params' if expert_dir else '$KOROL_DAPG_DIR'})")
        return path
    cache = Path(os.environ.get("KOROL_CACHE", Path.home() / ".cache" / "korol")) / "dapg"
    return fetch_policy(file, cache)
