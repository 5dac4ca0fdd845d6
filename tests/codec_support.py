"""Compiled pieces of a frame's codec that only the tests call: the unpacker, the physical
values and the E2E CRC over the payload word, built from the same generated expressions the
product's decoders inline (bus.codec `_unpack_expr`, `_physical_expr`, `_crc_expr`), so that
each can be checked on its own against cantools."""

from __future__ import annotations

from collections.abc import Callable

from finhil.bus.codec import Layout, _crc_expr, _physical_expr, _unpack_expr


def _function(name: str, arg: str, expr: str, env: dict) -> Callable:
    src = f"def {name}({arg}):\n    return {expr}\n"
    ns = dict(env)
    exec(compile(src, f"<test codec {name}>", "exec"), ns)
    fn = ns[name]
    fn.__source__ = src
    return fn


def compiled_unpack(lay: Layout) -> Callable[[int], dict[str, int]]:
    """`unpack(word) → raw dict` of a frame: what its decoders inline."""
    return _function("unpack", "word", _unpack_expr(lay), {})


def compiled_physical(lay: Layout) -> Callable[[dict[str, int]], dict[str, float]]:
    """`physical(raw) → SI dict` of a frame: what its physical decoder inlines."""
    return _function("physical", "raw", _physical_expr(lay), {})


def compiled_crc(lay: Layout) -> Callable[[int], int] | None:
    """`crc(word) → the E2E CRC byte` of a protected frame (None: unprotected)."""
    if lay.crc is None:
        return None
    expr, tables = _crc_expr(lay, "word")
    return _function("crc", "word", expr, tables)
