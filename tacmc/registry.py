"""Plugin discovery: every module of a package that defines a given attribute of a given
type (a filter's ``FILTER``, a matching channel's ``CHANNEL``), keyed by its ``name``."""

from __future__ import annotations

import importlib
import pkgutil


def discover(package: str, path, attr: str, kind: type, skip=()) -> dict:
    """``{plugin.name: plugin}`` of the modules of ``package`` (its ``__path__``) that define
    ``attr`` as an instance of ``kind``, in module-name order; two plugins of one name are an
    error."""
    found = {}
    for info in sorted(pkgutil.iter_modules(path), key=lambda m: m.name):
        if info.name in skip:
            continue
        plugin = getattr(importlib.import_module(f"{package}.{info.name}"), attr, None)
        if isinstance(plugin, kind):
            if plugin.name in found:
                raise RuntimeError(f"two {kind.__name__} plugins named {plugin.name!r}")
            found[plugin.name] = plugin
    return found
