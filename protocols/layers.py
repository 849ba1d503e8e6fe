"""The bench's one configuration order: flags, then environment, then file, then defaults.

Every configurable part resolves its values the same way (docs/operator.md, "Configuration"):
the scenario (:func:`bench.loop.scenario.resolve`), the bus (:func:`protocols.bus.resolve_bus_config`),
the flight software's ``[fsw]`` table (:func:`firmware_sim.config.load_config`) and the ground
link (:func:`bench.loop.ground.mavlink_link.resolve`). Each builds its :class:`Layer` list, highest
first, and :func:`resolve` picks, per key, the first layer that sets it and says which one did.
What a layer means (how a flag or an environment variable is spelled and parsed, which keys a
part knows) stays with the part; the order and the bookkeeping are here, once.

It lives in ``protocols``, the lowest room, because the bus resolves its configuration there
and every room above may import it.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple


class Layer(NamedTuple):
    """One source of values: its name as messages and ``_meta.sources`` show it, and its
    values (a key whose value is None is not set by this layer)."""
    source: str
    values: Mapping[str, Any]


def env_layer(environ: Mapping[str, str], variables: Mapping[str, str],
              source: str = "env") -> Layer:
    """The layer of the environment variables ``variables`` (key -> variable name) that are
    set and not empty; their values stay strings (the part parses them)."""
    return Layer(source, {key: environ[var] for key, var in variables.items()
                          if environ.get(var, "") != ""})


def pick(layers: Iterable[Layer], key: str) -> tuple[Any, str] | None:
    """(value, source) of the highest layer that sets ``key``, else None."""
    for layer in layers:
        value = layer.values.get(key)
        if value is not None:
            return value, layer.source
    return None


def resolve(layers: Iterable[Layer], keys: Iterable[str] | None = None) -> dict[str, tuple[Any, str]]:
    """Per key, (value, source) of the highest layer that sets it.

    ``layers`` are highest first; ``keys`` defaults to every key any layer sets. A key no
    layer sets is absent from the result."""
    layers = list(layers)
    if keys is None:
        keys = dict.fromkeys(k for layer in layers for k in layer.values)
    out = {}
    for key in keys:
        hit = pick(layers, key)
        if hit is not None:
            out[key] = hit
    return out


def values(resolved: Mapping[str, tuple[Any, str]]) -> dict[str, Any]:
    """The values of a :func:`resolve` result, without their sources."""
    return {k: v for k, (v, _source) in resolved.items()}
