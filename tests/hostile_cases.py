"""A seeded generator of hostile grasp cases: valid cases mutated in their
structure (types, shapes, extreme numbers, missing, unknown and duplicated
fields, huge integers, deep nesting) and in their bytes (truncation, bytes
that are not UTF-8, NaN and Infinity literals).

`mutations(cases, count, seed)` yields (kind, bytes) pairs, one case per
item, none containing a newline (so that each can be a .jsonl line).
"""

from __future__ import annotations

import json
import random

EXTREMES = [1e308, -1e308, 1e-308, -1e-308, 5e-324, 2.2e-308, 0.0, -0.0, 1.0000001e9, -1e10,
            1e-10, 10**400, -(10**400), 2**31, 2**63, -1, 3, 1e22]
LITERALS = ["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1" + "0" * 5000, "0x10", "+1",
            ".5", "1.", "01", "true", "null", '"1.0"', '"NaN"', '"inf"', "[]", "{}", '""']
WRONG_TYPES = [None, True, False, "text", "", [], {}, [[]], {"a": 1}, [1, 2, 3], [None]]


def _paths(node, prefix=()):
    """Every path (tuple of keys / indices) into a decoded JSON value."""
    yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _paths(value, prefix + (i,))


def _get(node, path):
    for key in path:
        node = node[key]
    return node


def _set(node, path, value):
    if not path:
        return value
    _get(node, path[:-1])[path[-1]] = value
    return node


def _dumps(obj) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


def _structural(rng: random.Random, case: dict):
    """(kind, bytes) of one structural mutation of a decoded case."""
    obj = json.loads(json.dumps(case))
    paths = list(_paths(obj))
    numbers = [p for p in paths if isinstance(_get(obj, p), (int, float))
               and not isinstance(_get(obj, p), bool)]
    containers = [p for p in paths if p and isinstance(_get(obj, p[:-1]), dict)]
    lists = [p for p in paths if isinstance(_get(obj, p), list) and _get(obj, p)]
    kind = rng.choice(["extreme", "extreme", "literal", "literal", "type", "delete", "unknown",
                       "duplicate", "shorter", "longer", "deep", "scale", "facets", "count"])
    if kind == "extreme":
        path, value = rng.choice(numbers), rng.choice(EXTREMES)
        return f"extreme {path} = {value!r:.40}", _dumps(_set(obj, path, value))
    if kind == "literal":  # a token that json.dumps cannot write, put into the text
        path, token = rng.choice(numbers), rng.choice(LITERALS)
        marker = "__HOSTILE__"
        text = _dumps(_set(obj, path, marker)).replace(b'"' + marker.encode() + b'"',
                                                       token.encode())
        return f"literal {path} = {token:.20}", text
    if kind == "type":
        path = rng.choice(paths[1:])
        return f"type {path}", _dumps(_set(obj, path, rng.choice(WRONG_TYPES)))
    if kind == "delete":
        path = rng.choice(containers)
        del _get(obj, path[:-1])[path[-1]]
        return f"delete {path}", _dumps(obj)
    if kind == "unknown":
        path = rng.choice([p for p in paths if isinstance(_get(obj, p), dict)])
        _get(obj, path)["surprise"] = 1
        return f"unknown field at {path}", _dumps(obj)
    if kind == "duplicate":
        key = rng.choice(sorted(obj))
        text = _dumps(obj)
        return f"duplicate {key}", text[:-1] + b', "' + key.encode() + b'": 0.5}'
    if kind in ("shorter", "longer"):
        path = rng.choice(lists)
        items = _get(obj, path)
        if kind == "shorter":
            items.pop(rng.randrange(len(items)))
        else:
            items.append(json.loads(json.dumps(rng.choice(items))))
        return f"{kind} {path}", _dumps(obj)
    if kind == "deep":
        depth = rng.choice([40, 1000, 100000])
        text = _dumps(_set(obj, rng.choice(paths[1:]), "__DEEP__"))
        return f"deep {depth}", text.replace(b'"__DEEP__"', b"[" * depth + b"1" + b"]" * depth)
    if kind == "scale":  # every number of one array multiplied: overflow later on
        path = rng.choice(lists)
        factor = rng.choice([1e300, 1e-300, 1e154, -1e200, 1e12, 1e3, 1e-3, -1.0])
        scaled = json.loads(json.dumps(_get(obj, path)), parse_float=lambda s: float(s) * factor,
                            parse_int=lambda s: int(s) * factor)
        return f"scale {path} x {factor:g}", _dumps(_set(obj, path, scaled))
    if kind == "facets":
        value = rng.choice([0, 2, 3, 4, 64, 65, 1000, 2**31, 10**400, -5, 8.0, "8"])
        obj["facets"] = value
        return f"facets = {value!r:.30}", _dumps(obj)
    # count: many contacts, joints or vertices
    what = rng.choice(["contacts", "vertices"])
    if what == "contacts":
        obj["contacts"] = obj["contacts"] * rng.choice([2, 6, 40])
    elif "vertices" in obj["rews"]:
        obj["rews"]["vertices"] = obj["rews"]["vertices"] * rng.choice([30, 300])
    return f"count {what}", _dumps(obj)


def _textual(rng: random.Random, text: bytes):
    """(kind, bytes) of one byte-level mutation of a case's text."""
    kind = rng.choice(["truncate", "bad bytes", "garbage", "empty object", "array"])
    if kind == "truncate":
        cut = rng.randrange(1, len(text))
        return f"truncate at {cut}", text[:cut]
    if kind == "bad bytes":
        at = rng.randrange(len(text))
        bad = rng.choice([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x00", b"\xfe\xff"])
        return f"bad bytes at {at}", text[:at] + bad + text[at:]
    if kind == "garbage":
        return "garbage", rng.choice([b"not json", b"{", b"]", b"1", b'"case"', b"nul", b"\t{}"])
    if kind == "empty object":
        return "empty object", b"{}"
    return "array of cases", b"[" + text + b"]"


def mutations(cases: list[dict], count: int, seed: int):
    """`count` (kind, bytes) mutations of the given valid cases (seeded)."""
    rng = random.Random(seed)
    for _ in range(count):
        case = rng.choice(cases)
        if rng.random() < 0.8:
            kind, text = _structural(rng, case)
        else:
            kind, text = _textual(rng, _dumps(case))
        yield kind, text.replace(b"\n", b" ").replace(b"\r", b" ")
