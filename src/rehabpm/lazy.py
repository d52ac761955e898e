"""Names a package loads when first used (PEP 562): the facade, ``rt``, ``components``.

A package lists where each public name lives and sets, in its ``__init__``::

    __getattr__, __dir__ = lazy_names(__name__, globals(), {"Twin": "rehabpm.twin", ...})

Importing the package then imports none of those modules; the first use of a
name imports its module and keeps the value as a plain attribute.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_names"]


def lazy_names(
    package: str,
    namespace: dict[str, Any],
    homes: Mapping[str, str],
    computed: Mapping[str, Callable[[], Any]] | None = None,
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` (its globals are ``namespace``).

    ``homes`` maps each name to the module that defines it; ``computed`` maps a
    name to a function that makes its value on first use (e.g. a registry).
    """
    computed = dict(computed or {})

    def getattr_(name: str) -> Any:
        if name in computed:
            value = computed[name]()
        elif name in homes:
            value = getattr(importlib.import_module(homes[name]), name)
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value  # once loaded, a plain attribute
        return value

    def dir_() -> list[str]:
        return sorted({*namespace, *homes, *computed})

    return getattr_, dir_
