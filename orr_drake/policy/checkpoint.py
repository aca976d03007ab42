"""Policy checkpoints: where the shipped ones live, how a file is found and read.

``load_policy`` reads with ``torch.load(weights_only=True)`` (no code runs from the file)
and checks the file against the network its config describes, so a wrong file is one line
naming the file and what does not fit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from orr_drake.config import brief
from orr_drake.errors import OrrError
from orr_drake.paths import default_policy
from orr_drake.plants.layout import Layout
from orr_drake.policy.networks import build_policy
from orr_drake.policy.observation import NODE_FEATURES, ROBOT_FEATURES


def resolve_policy(layout: Layout, policy: str | Path | None = None, method: str = "orr") -> Path:
    """The checkpoint of ``method`` for ``layout``'s scenario: ``policy`` if given, else
    ``paths.default_policy``: ``$ORR_POLICY`` (``orr`` only), else the shipped one (its
    ``models/shipped.yaml`` entry, or ``models/<method>_<scenario>/policy.pt``).

    Raises:
        OrrError: no such file (one line saying how to get one).
    """
    path = Path(policy) if policy else default_policy(method, layout.scenario.name)
    if not path.is_file():
        raise OrrError(
            f"--policy: no policy checkpoint at '{path}'; expected a policy.pt from "
            f"`orr-nav train --method {method} --scenario {layout.scenario.name} --out DIR` "
            "(pass --policy DIR/policy.pt)"
        )
    return path


POLICY_FORMAT = "orr_drake.policy/1"


def load_policy(path: str | Path, init_weights: bool = True) -> tuple[ActorCriticPolicy, dict[str, Any]]:
    """Load a ``policy.pt`` written by ``train`` into a fresh network, in eval mode.

    ``init_weights``: ``build_policy``'s (False: skip the initialisation the loaded weights
    replace, for inference; the result is the same network, bit for bit).

    Reads with ``torch.load(map_location="cpu", weights_only=True)`` (no code runs from the
    file). Raises ``OrrError`` with one line naming the file and what did not fit: an
    unreadable file, a wrong format, missing/unexpected parameters, or a shape mismatch.
    """
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # any unreadable file is the same user error, whatever the cause
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        first = first if len(first) <= 100 else first[:97] + "..."  # torch's own lines run long
        raise OrrError(f"{path}: cannot read policy checkpoint ({type(e).__name__}: {first})") from None
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        fmt = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise OrrError(f"{path}: not an orr_drake policy checkpoint (format {fmt!r}, "
                       f"expected {POLICY_FORMAT!r})")
    config, state = payload.get("config"), payload.get("state_dict")
    if not isinstance(config, dict) or not isinstance(state, dict):
        raise OrrError(f"{path}: policy checkpoint lacks 'config' or 'state_dict'")
    check_config(path, config)  # before anything is allocated from the file's sizes
    try:
        policy = build_policy(config, init_weights=init_weights)
    except (KeyError, TypeError, ValueError) as e:
        raise OrrError(f"{path}: field 'config': cannot build the network ({e})") from None
    check_state_dict(path, policy, state, config)
    policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    return policy, config


#: What a checkpoint's config may ask for: sizes beyond these are refused before building.
MAX_SCAN_BEAMS, MAX_NODES, MAX_WIDTH, MAX_LAYERS = 4096, 1024, 4096, 16


def check_config(path: str | Path, config: dict[str, Any]) -> None:
    """Raise a one-line ``OrrError`` unless ``config`` describes a network of this package
    with sane sizes (a config asking for a million nodes would allocate gigabytes)."""
    def bad(field: str, expected: str, got: Any) -> OrrError:
        return OrrError(f"{path}: field 'config.{field}': expected {expected}, got {brief(got, 40)}")

    if config.get("policy") not in ("orr", "mlp"):
        raise bad("policy", "'orr' or 'mlp'", config.get("policy"))
    sizes = config.get("sizes")
    if not isinstance(sizes, dict):
        raise bad("sizes", "a mapping", sizes)
    fixed = {"robot_dim": ROBOT_FEATURES, "node_dim": NODE_FEATURES}
    ranges = {"scan_beams": (1, MAX_SCAN_BEAMS), "max_nodes": (2, MAX_NODES)}
    for key, want in fixed.items():
        if sizes.get(key) != want:
            raise bad(f"sizes.{key}", str(want), sizes.get(key))
    for key, (lo, hi) in ranges.items():
        v = sizes.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise bad(f"sizes.{key}", f"an integer in [{lo}, {hi}]", v)
    arch = config.get("net_arch")
    layers = list(arch.values()) if isinstance(arch, dict) else [arch] if arch is not None else []
    for widths in layers:
        if not isinstance(widths, list) or len(widths) > MAX_LAYERS or not all(
                isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_WIDTH for w in widths):
            raise bad("net_arch", f"lists of at most {MAX_LAYERS} widths in [1, {MAX_WIDTH}]", arch)
    fkw = config.get("features_kwargs", {})
    if not isinstance(fkw, dict):
        raise bad("features_kwargs", "a mapping", fkw)
    for key, v in fkw.items():
        if isinstance(v, int) and not isinstance(v, bool) and not 1 <= v <= MAX_WIDTH:
            raise bad(f"features_kwargs.{key}", f"an integer in [1, {MAX_WIDTH}]", v)


def check_state_dict(path: str | Path, module: nn.Module, state: dict[str, Any],
                     config: dict[str, Any]) -> None:
    """Raise a one-line ``OrrError`` if ``state`` does not fit ``module`` exactly."""
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k} {tuple(state[k].shape)} vs network {tuple(v.shape)}" for k, v in own.items()
              if k in state and tuple(getattr(state[k], "shape", ())) != tuple(v.shape)]
    if not (missing or unexpected or shapes):
        return
    what = []
    if missing:
        what.append(f"missing {len(missing)} parameters (e.g. {', '.join(missing[:3])})")
    if unexpected:
        what.append(f"unexpected {len(unexpected)} parameters (e.g. {', '.join(unexpected[:3])})")
    if shapes:
        what.append(f"{len(shapes)} shape mismatches (e.g. {shapes[0]})")
    net = f"policy={config.get('policy')!r}, features={config.get('features_kwargs', {})}"
    raise OrrError(f"{path}: field 'state_dict' does not fit the network ({net}): " + "; ".join(what))


def same_checkpoint(a: str | Path, b: str | Path) -> bool:
    """Whether two checkpoint files hold the same payload: equal keys, equal non-tensor
    values (format, config) and bit-equal tensors, whatever their bytes (files saved before
    ``fileio.atomic_torch_save`` wrote stable bytes name their archive after a random temp
    file). False where either is missing or unreadable."""
    def load(path: str | Path) -> Any:
        try:
            return torch.load(path, map_location="cpu", weights_only=True)
        except Exception:  # as in load_policy: any unreadable file is unreadable, whatever torch raises
            return None

    def equal(x: Any, y: Any) -> bool:
        if isinstance(x, torch.Tensor) or isinstance(y, torch.Tensor):
            return (isinstance(x, torch.Tensor) and isinstance(y, torch.Tensor) and x.dtype == y.dtype
                    and x.shape == y.shape and torch.equal(x, y))
        if isinstance(x, dict) and isinstance(y, dict):
            return x.keys() == y.keys() and all(equal(x[k], y[k]) for k in x)
        if isinstance(x, (list, tuple)) and isinstance(y, (list, tuple)):  # may hold tensors
            return type(x) is type(y) and len(x) == len(y) and all(map(equal, x, y))
        return type(x) is type(y) and x == y

    first, second = load(a), load(b)
    return first is not None and second is not None and equal(first, second)
