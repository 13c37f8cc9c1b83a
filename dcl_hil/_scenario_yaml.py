"""Reading a scenario file: bounded, UTF-8, safe YAML in which every key is given once.

`yaml.safe_load` lets the last of two equal keys win in silence and reads `1e9` as a string
(YAML 1.1 wants a dot: `1.0e+9`). The loader here is a `SafeLoader` subclass that reads YAML 1.2
floats as numbers and refuses a repeated key, naming its dotted path and both lines, so a typo
or a pasted block never changes a scenario unseen. Nothing but plain data is ever constructed.
"""

from __future__ import annotations

import pathlib
import re
from typing import Any

import yaml

from dcl_hil.errors import ConfigError

MAX_FILE_BYTES = 8 * 1024 * 1024  # ~500× the paper's 10-trial file
MAX_DEPTH = 64  # nested mappings/lists; a scenario needs 5

_FLOAT_12 = re.compile(
    r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"
)  # YAML 1.2 exponent forms YAML 1.1 misses (1e9, 2.5E-3, .5e1)
_MERGE = "tag:yaml.org,2002:merge"


class _ScenarioLoader(yaml.SafeLoader):
    """SafeLoader + YAML 1.2 exponent floats + a nesting bound (PyYAML's scanner is quadratic
    in bracket depth and its composer recursive); duplicate keys are found on the node tree."""

    _depth = 0

    def fetch_flow_collection_start(self, TokenClass: type) -> None:
        if self.flow_level >= MAX_DEPTH:
            raise yaml.scanner.ScannerError(
                None, None, f"more than {MAX_DEPTH} nested brackets", self.get_mark()
            )
        super().fetch_flow_collection_start(TokenClass)

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"more than {MAX_DEPTH} nested levels", self.peek_event().start_mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_ScenarioLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))


def _duplicate(root: yaml.Node) -> tuple[str, int, int] | None:
    """(dotted path, first line, second line) of the first key given twice, or None."""
    stack: list[tuple[yaml.Node, str]] = [(root, "")]
    seen_nodes: set[int] = set()  # aliases share nodes: visit each once (linear, bomb-proof)
    while stack:
        node, path = stack.pop()
        if id(node) in seen_nodes:
            continue
        seen_nodes.add(id(node))
        if isinstance(node, yaml.MappingNode):
            lines: dict[str, int] = {}
            for key, value in node.value:
                if key.tag == _MERGE or not isinstance(key, yaml.ScalarNode):
                    continue
                name = f"{path}.{key.value}" if path else str(key.value)
                if key.value in lines:
                    return name, lines[key.value], key.start_mark.line + 1
                lines[key.value] = key.start_mark.line + 1
                stack.append((value, name))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, f"{path}[{i}]") for i, v in enumerate(node.value))
    return None


def parse_yaml(text: str, source: str, what: str = "scenario") -> Any:
    """The plain data of one YAML document (raises `ConfigError` with a line number)."""
    loader = None
    try:
        loader = _ScenarioLoader(text)
        root = loader.get_single_node()
        if root is None:
            return None
        dup = _duplicate(root)
        if dup is not None:
            field, first, second = dup
            raise ConfigError(
                field, f"is given twice in {source!r} (lines {first} and {second}); keep one"
            )
        return loader.construct_document(root)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(what, f"{source!r} is not valid YAML{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(what, f"{source!r} is nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()


def read_yaml(path: pathlib.Path, what: str = "scenario") -> Any:
    """Read and parse a YAML file (`what` names it in errors): at most `MAX_FILE_BYTES`, UTF-8,
    one document."""
    source = str(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(what, f"cannot read {source!r}: {exc.strerror}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(
            what, f"{source!r} is larger than {MAX_FILE_BYTES >> 20} MiB; not a {what} file"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            what,
            f"{source!r} is not UTF-8 text (byte 0x{raw[exc.start]:02X} at offset {exc.start})",
        ) from None
    return parse_yaml(text, source, what)
