"""The one registry of BVH builders.

A builder module registers itself with :func:`register_builder`; ``bonsai_bvh.build``, the CLI's
``--method`` choices, the benchmark and the parametrised tests all read :func:`methods`, so a
new builder needs no edits anywhere else. An unknown name raises a ``ValueError`` that lists the
valid ones.

A builder is a Python function ``fn(refs, geometry, options, progress) -> BuildResult``
(see ``builders/common.py``): it receives the references of every face and the triangle geometry
(for the builders that split triangles), and returns binary nodes plus the references in leaf order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .options import BuildOptions


@dataclass(frozen=True)
class BuilderSpec:
    """What the registry knows about one builder."""

    name: str
    options_cls: type[BuildOptions]
    fn: Callable
    summary: str
    reference: str
    splits: bool  # True when the builder may create several references per face


_REGISTRY: dict[str, BuilderSpec] = {}


def register_builder(name: str, options_cls: type[BuildOptions], summary: str, reference: str,
                     splits: bool = False):
    """Decorator that registers ``fn`` as the builder ``name``."""

    def deco(fn):
        if name in _REGISTRY:
            raise RuntimeError(f"builder {name!r} registered twice")
        _REGISTRY[name] = BuilderSpec(name, options_cls, fn, summary, reference, splits)
        return fn

    return deco


def _load_builders():
    # Importing the package registers every builder (builders/__init__.py imports each module).
    from . import builders  # noqa: F401


def methods() -> list[str]:
    """Names of the registered builders, in registration order."""
    _load_builders()
    return list(_REGISTRY)


def get_builder(method) -> BuilderSpec:
    """The spec of ``method``; raises ``ValueError`` listing the valid names for an unknown one."""
    _load_builders()
    if not isinstance(method, str):
        raise TypeError(f"method must be a string, got {method!r} ({type(method).__name__})")
    try:
        return _REGISTRY[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; valid methods: {', '.join(_REGISTRY)}") from None
