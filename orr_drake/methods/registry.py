"""The method registry: names → factories, the built-in ones loaded only when chosen.

A *method* is any Drake System whose input ports take names from
``orr_drake.diagram.METHOD_INPUTS`` and that has an output port ``command`` (``[v, w]``);
``factory(layout, **method_kwargs)`` builds it for one episode. The built-in methods are
listed here by module path, so that naming them (``method_names``, ``orr-nav methods``)
imports nothing: the learned methods pull in torch only when one is built. Users add
their own with ``register_method``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace

from pydrake.systems.framework import System

from orr_drake.errors import OrrError

MethodFactory = Callable[..., System]  # factory(layout, **method_kwargs) -> System


@dataclass(frozen=True)
class MethodEntry:
    """A registered method: its factory (or ``"module:function"`` until first use)."""

    factory: MethodFactory | str
    description: str = ""
    #: True for the methods that run a policy checkpoint (they take ``policy=``).
    learned: bool = False
    #: Whose shipped checkpoint a learned method loads without ``policy=``
    #: (``paths.shipped_policy(checkpoint, scenario)``): ``orr_raw`` runs ``orr``'s.
    checkpoint: str | None = None


#: The built-in methods, by module path (loaded on first use).
BUILTIN_METHODS: dict[str, MethodEntry] = {
    "goal_seeker": MethodEntry("orr_drake.methods.goal_seeker:make_goal_seeker",
                               "drive at the goal with a heading PID, ignoring obstacles"),
    "classical": MethodEntry("orr_drake.methods.classical:make_classical",
                             "OMPL global path + D* Lite avoidance + pure pursuit + PID"),
    "orr": MethodEntry("orr_drake.methods.orr:make_orr",
                       "relation-aware policy (--policy FILE) behind a LiDAR speed governor, with the "
                       "D* Lite fallback when Conf < 0.2", learned=True, checkpoint="orr"),
    "orr_raw": MethodEntry("orr_drake.methods.orr:make_orr_raw",
                           "orr without the speed governor on the policy's command (the paper's wiring)",
                           learned=True, checkpoint="orr"),
    "orca": MethodEntry("orr_drake.methods.orca:make_orca",
                        "the robot as an ORCA agent (pyrvo) along the global path + PID"),
    "dqn_slam": MethodEntry("orr_drake.methods.dqn_slam:make_dqn_slam",
                            "DQN over discrete (v, w) on an online log-odds occupancy map (--policy FILE)",
                            learned=True, checkpoint="dqn_slam"),
    "no_orr": MethodEntry("orr_drake.methods.orr:make_no_orr",
                          "RL navigation without ORR: the same network without the relation module",
                          learned=True, checkpoint="no_orr"),
    "ppo": MethodEntry("orr_drake.methods.orr:make_ppo",
                       "traditional PPO: an MLP policy over scan and goal, no relation features",
                       learned=True, checkpoint="ppo"),
}

_METHODS: dict[str, MethodEntry] = dict(BUILTIN_METHODS)


def register_method(name: str, factory: MethodFactory, description: str = "", learned: bool = False) -> None:
    """Make ``factory(layout, **method_kwargs) -> System`` selectable as ``--method name``
    (replacing a method of that name). ``learned=True`` lets it take ``--policy``."""
    if not isinstance(name, str) or not name:
        raise OrrError(f"register_method: name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise OrrError(f"register_method '{name}': factory must be callable, got {type(factory).__name__}")
    _METHODS[name] = MethodEntry(factory, description, learned)


def method_names() -> list[str]:
    """Names of the registered methods."""
    return sorted(_METHODS)


def default_checkpoint(name: str) -> str | None:
    """Whose shipped checkpoint method ``name`` loads without ``policy=`` (None: none, or
    a method registered without saying)."""
    entry = _METHODS.get(name)
    return entry.checkpoint if entry else None


def method_description(name: str) -> str:
    """One-line description of a registered method ("" for an unknown one)."""
    entry = _METHODS.get(name)
    return entry.description if entry else ""


def learned_method_names() -> list[str]:
    """The registered methods that run a policy checkpoint (take ``policy=``)."""
    return sorted(n for n, e in _METHODS.items() if e.learned)


def method_factory(name: str) -> MethodFactory:
    """The factory of method ``name``, importing a built-in method's module on first use.

    Raises:
        OrrError: unknown method (one line listing the known ones).
    """
    entry = _METHODS.get(name)
    if entry is None:
        raise OrrError(f"--method: unknown method '{name}'; expected one of: {', '.join(method_names())}")
    if isinstance(entry.factory, str):
        module, _, attr = entry.factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
        entry = replace(entry, factory=factory)  # every other field kept (its checkpoint too)
        _METHODS[name] = entry
    return entry.factory


__all__ = ["BUILTIN_METHODS", "MethodEntry", "MethodFactory", "learned_method_names", "method_description",
           "method_factory", "method_names", "register_method"]
