"""Estimators (pure numpy/scipy): DR, SL, CCL, DCL, CCL-LM, DCL-LM, NAIVE, chosen by name.

    from dcl_hil.estimator import create, method_class, METHODS
    method = create("DCL-LM", initial={1: (x0, P0), ...}, t0=t0, config=cfg, link=link)

The table maps a name to (module, class); a module is imported only when its method is chosen,
as python-can's BACKENDS does. An unknown name raises `UnknownMethodError` listing the valid ones.
`SCHMIDT-CCL` is the test oracle of estimation.md §3.1, registered but not part of `METHODS`;
`CCL-DEPLOYED` / `CCL-LM-DEPLOYED` (`deployed_ccl.py`) stream raw data over `link=` to a centre
(options `late="drop"|"reprocess"`, `centre=`, `horizon_s=`), also outside `METHODS`:
`DEPLOYED` maps a method to the name of its deployed variant.
"""

from __future__ import annotations

import importlib

from dcl_hil.estimator.errors import UnknownMethodError

METHODS: dict[str, tuple[str, str]] = {
    "DR": ("dcl_hil.estimator.baselines", "DeadReckoning"),
    "SL": ("dcl_hil.estimator.baselines", "SingleRobotLandmarks"),
    "CCL": ("dcl_hil.estimator.joint", "CCL"),
    "DCL": ("dcl_hil.estimator.dcl", "DCL"),
    "CCL-LM": ("dcl_hil.estimator.joint", "CCLLM"),
    "DCL-LM": ("dcl_hil.estimator.dcl", "DCLLM"),
    "NAIVE": ("dcl_hil.estimator.baselines", "Naive"),
}
# The same methods as deployed over a link (not in the default list; the runner asks for them).
_DEPLOYED_CLASSES: dict[str, tuple[str, str]] = {
    "CCL": ("dcl_hil.estimator.deployed_ccl", "DeployedCCL"),
    "CCL-LM": ("dcl_hil.estimator.deployed_ccl", "DeployedCCLLM"),
}
# method → the registered name of its deployed variant ("CCL" → "CCL-DEPLOYED")
DEPLOYED: dict[str, str] = {name: f"{name}-DEPLOYED" for name in _DEPLOYED_CLASSES}
ORACLES: dict[str, tuple[str, str]] = {"SCHMIDT-CCL": ("dcl_hil.estimator.joint", "SchmidtCCL")}
_REGISTRY = {
    **METHODS,
    **{DEPLOYED[name]: entry for name, entry in _DEPLOYED_CLASSES.items()},
    **ORACLES,
}


def method_class(name: str) -> type:
    """The class registered under `name` (case-insensitive)."""
    entry = _REGISTRY.get(name.upper())
    if entry is None:
        raise UnknownMethodError(name, list(_REGISTRY))
    module, cls = entry
    return getattr(importlib.import_module(module), cls)


def create(name: str, initial, t0: float, config=None, **options):
    """Build a method; `options` go to its constructor (e.g. `link=` for DCL)."""
    cls = method_class(name)
    if "link" in options and not getattr(cls, "uses_link", False):
        options = {k: v for k, v in options.items() if k != "link"}
    return cls(initial, t0, config, **options)


__all__ = ["DEPLOYED", "METHODS", "ORACLES", "create", "method_class"]
