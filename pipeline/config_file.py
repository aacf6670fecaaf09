"""Reading a config file: YAML through a bounded safe loader, UTF-8 only, and `base:` chains merged key by key.
What the mapping means is config.py's; this module only turns a file into a mapping, or says why it cannot."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


def _merged(base: dict, over: dict) -> dict:
    """`over` on top of `base`, mappings merged key by key, anything else (lists too) replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# Bounds on what a config file may make the reader do: a config is a page of settings, never megabytes.
MAX_CONFIG_BYTES = 1 << 20
MAX_YAML_ALIASES = 100  # `&anchor` reuse (`base:` is the way to share settings); nested aliases grow exponentially
MAX_BASE_CHAIN = 8
MAX_CONFIG_VALUES = 100_000  # values after aliases are expanded (the paper config has ~1,500)
MAX_YAML_DEPTH = 32  # levels of nesting (a config needs 6: cases[i].orientation.control.ids[j])


class _BoundedLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses more than MAX_YAML_ALIASES alias references (nine nested lists of nine aliases
    each, a "billion laughs" file of 300 bytes, expand to 9^9 strings and exhaust memory) and more than
    MAX_YAML_DEPTH levels of nesting (PyYAML composes a node recursively: "[[[[...]]]]" a few thousand deep ends in
    a RecursionError)."""

    def compose_node(self, parent, index):  # noqa: ANN001 - PyYAML's signature
        if self.check_event(yaml.AliasEvent):
            self._aliases = getattr(self, "_aliases", 0) + 1
            if self._aliases > MAX_YAML_ALIASES:
                raise yaml.YAMLError(f"more than {MAX_YAML_ALIASES} alias references (*name)")
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.MarkedYAMLError(problem=f"more than {MAX_YAML_DEPTH} levels of nesting", problem_mark=mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _count_values(data: Any, limit: int) -> int:
    """Values in a loaded YAML tree as if every alias were a copy, counted only up to just past `limit` (a
    shared subtree is walked once per reference, so an alias bomb stops the count, not the machine)."""
    count, stack = 0, [data]
    while stack and count <= limit:
        node = stack.pop()
        count += 1
        if isinstance(node, dict):
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return count


def read_config_yaml(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """The YAML mapping of a config file, with `base: OTHER.yaml` (relative to the file) read first and this
    file's keys merged over it, so that a variant of a config states only what differs."""
    if not path.is_file():
        raise ConfigError(f"{path}: expected a YAML config file, found nothing there; fix: check the path")
    if path.resolve() in chain:
        raise ConfigError(f"{path}: `base:` chain loops back to itself; fix: point base at another config")
    if len(chain) >= MAX_BASE_CHAIN:
        raise ConfigError(f"{path}: expected at most {MAX_BASE_CHAIN} configs in a `base:` chain, found more; "
                          "fix: point base at a config nearer the root")  # fmt: skip
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: expected a config file of at most {MAX_CONFIG_BYTES} bytes, found {size}; "
                          "fix: check that this is the config and not another file")  # fmt: skip
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: expected UTF-8 text, found byte {exc.object[exc.start]:#04x} at offset "
                          f"{exc.start}; fix: save the file as UTF-8") from None  # fmt: skip
    try:
        data = yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc}); fix: correct the syntax at the position shown") from None
    except (ValueError, OverflowError) as exc:  # a scalar PyYAML resolves but cannot build: 2001-02-30, 10^5000
        raise ConfigError(f"{path}: not valid YAML (a value that cannot be read: {str(exc).split(';')[0][:200]}); "
                          "fix: correct the value, or quote it if it is text") from None  # fmt: skip
    if _count_values(data, MAX_CONFIG_VALUES) > MAX_CONFIG_VALUES:
        raise ConfigError(f"{path}: expected at most {MAX_CONFIG_VALUES} values once aliases (*name) are expanded, "
                          "found more; fix: write the values out, or share settings with `base:`")  # fmt: skip
    if not isinstance(data, dict) or "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str) or Path(base).suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(f"{path}: base: expected the path of another config file (.yaml or .yml), found {base!r}; "
                          "fix: point base at a config")  # fmt: skip
    return _merged(read_config_yaml(path.parent / base, chain + (path.resolve(),)), data)
