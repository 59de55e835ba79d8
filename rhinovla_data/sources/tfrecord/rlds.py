"""RLDS episodes from TFDS shards: `features.json` specs and per-step episode splitting.

`rlds_episode` turns one parsed episode Example (TFDS flattens the nested episode into keys
such as ``steps/observation/state`` holding all T steps back to back) into per-step arrays
shaped (T, *shape) from TFDS ``features.json`` (`load_features_json`,
`flatten_features_json`); `read_rlds_episodes` does it for every Example of one shard.
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import EpisodeError
from rhinovla_data.sources.tfrecord.example import read_examples
from rhinovla_data.sources.tfrecord.records import TFRecordError

__all__ = ["load_features_json", "flatten_features_json", "rlds_episode", "read_rlds_episodes"]

_IMAGE_MAGIC = (b"\xff\xd8\xff", b"\x89PNG")


def load_features_json(path: str | os.PathLike) -> dict:
    """Load a TFDS ``features.json`` (a file, or a dataset version folder holding one).

    Raises TFRecordError naming the file for one that is not a regular file, not UTF-8, not JSON,
    or not a JSON object whose feature tree `flatten_features_json` can walk.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "features.json"
    if p.exists() and not p.is_file():
        raise TFRecordError("not a regular file (rule: features.json is a JSON file TFDS writes)", path=p)
    try:
        doc = json.loads(p.read_bytes().decode("utf-8"))
    except OSError as err:
        raise TFRecordError(f"unreadable ({err.strerror})", path=p) from err
    except UnicodeDecodeError as err:
        raise TFRecordError(f"not UTF-8 text (byte {err.start}) (rule: features.json is a JSON file TFDS writes)", path=p) from err
    except json.JSONDecodeError as err:
        raise TFRecordError(f"not JSON ({err.msg} at line {err.lineno} column {err.colno}) (rule: features.json is a JSON file TFDS writes)", path=p) from err
    if not isinstance(doc, dict):
        raise TFRecordError(f"a JSON {type(doc).__name__}, not an object with a feature tree (rule: TFDS features.json layout)", path=p)
    try:
        flatten_features_json(doc)
    except (AttributeError, TypeError, KeyError, ValueError) as err:
        raise TFRecordError(f"its feature tree does not have the TFDS layout ({type(err).__name__}: {err})", path=p) from err
    return doc


def _dims(tensor: Mapping) -> tuple[int, ...]:
    return tuple(int(d) for d in tensor.get("shape", {}).get("dimensions", []))


def flatten_features_json(features_json: Mapping) -> dict[str, dict]:
    """{flat key (as stored in the Example, e.g. 'steps/observation/state'): spec}.

    spec: {'kind': 'tensor'|'image'|'text'|'label'|'other', 'shape': tuple (per step),
    'dtype': str, 'encoding': str, 'sequence': bool (inside a Dataset/Sequence)}.
    """
    out: dict[str, dict] = {}

    def walk(node: Mapping, prefix: str, in_seq: bool) -> None:
        if "featuresDict" in node:
            for k, v in node["featuresDict"].get("features", {}).items():
                walk(v, f"{prefix}{k}/", in_seq)
            return
        if "sequence" in node:
            walk(node["sequence"]["feature"], prefix, True)
            return
        key = prefix.rstrip("/")
        spec: dict[str, Any] = {"sequence": in_seq, "encoding": "none"}
        if "tensor" in node:
            t = node["tensor"]
            spec.update(kind="tensor", shape=_dims(t), dtype=t.get("dtype", "float32"),
                        encoding=t.get("encoding", "none") or "none")
        elif "image" in node:
            t = node["image"]
            spec.update(kind="image", shape=_dims(t), dtype=t.get("dtype", "uint8"),
                        format=t.get("encodingFormat", ""))
        elif "text" in node:
            spec.update(kind="text", shape=(), dtype="string")
        elif "classLabel" in node:
            spec.update(kind="label", shape=(), dtype="int64")
        else:
            spec.update(kind="other", shape=None, dtype=None)
        out[key] = spec

    walk(features_json, "", False)
    return out


def _np_dtype(name: str | None) -> np.dtype | None:
    if not name or name in ("string", "str"):
        return None
    try:
        return np.dtype("bool" if name == "bool" else name)
    except TypeError:
        return None


def _looks_text(key: str, vals: list[bytes]) -> bool:
    leaf = key.rsplit("/", 1)[-1]
    if leaf.startswith(("image", "depth", "rgb", "wrist")) or any(v.startswith(_IMAGE_MAGIC) for v in vals):
        return False
    try:
        for v in vals:
            v.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def _convert(key: str, value: np.ndarray | list[bytes], count: int | None,
             spec: dict | None, problems: list[str]) -> Any:
    """Shape one flat feature: count=T for per-step keys (leading axis T), None for episode keys."""
    lead = () if count is None else (count,)
    if (isinstance(value, list) and not value and spec and spec["kind"] in ("tensor", "label")
            and spec["encoding"] == "none" and spec["dtype"] not in ("string", "str")):
        value = np.empty(0, dtype=np.float32)  # an empty Feature (no kind set) for a numeric key
    if isinstance(value, list):  # bytes_list
        kind = spec["kind"] if spec else None
        if spec and kind == "tensor" and spec["encoding"] in ("bytes", "zlib"):
            dt = _np_dtype(spec["dtype"])
            shape = spec["shape"]
            arrs = []
            for v in value:
                raw = zlib.decompress(v) if spec["encoding"] == "zlib" else v
                arrs.append(np.frombuffer(raw, dtype=dt).reshape(shape))
            if count is not None and len(arrs) != count:
                problems.append(f"{key}: {len(arrs)} encoded tensors for {count} steps")
                return value
            if count is None:
                return arrs[0] if len(arrs) == 1 else arrs
            return np.stack(arrs) if arrs else np.empty((0, *shape), dtype=dt)
        text = kind == "text" if spec else _looks_text(key, value)
        vals: list = [v.decode("utf-8", errors="replace") for v in value] if text else list(value)
        if count is None:
            return vals[0] if len(vals) == 1 else vals
        if len(vals) == count:
            return vals
        if count and len(vals) % count == 0:
            k = len(vals) // count
            return [vals[i * k : (i + 1) * k] for i in range(count)]
        problems.append(f"{key}: {len(vals)} byte strings do not split into {count} steps")
        return vals
    # numeric
    arr = value
    shape = spec["shape"] if spec and spec.get("shape") is not None else None
    dt = _np_dtype(spec["dtype"]) if spec else None
    if shape is not None and shape.count(-1) <= 1:
        per = int(np.prod([d for d in shape if d != -1], dtype=np.int64)) if shape else 1
        n_lead = count if count is not None else 1
        if -1 in shape:
            ok = per > 0 and arr.size % (n_lead * per) == 0 if n_lead else arr.size == 0
        else:
            ok = arr.size == n_lead * per
        if not ok:
            problems.append(f"{key}: {arr.size} values do not fit {lead + shape}"
                            f" ({'per-step shape ' + str(shape) if count is not None else 'shape'})")
            return arr
        out = arr.reshape(lead + shape) if arr.size or -1 not in shape else arr.reshape(
            lead + tuple(0 if d == -1 else d for d in shape))
    elif count is not None:
        if count == 0:
            if arr.size:
                problems.append(f"{key}: {arr.size} values for 0 steps")
            out = arr.reshape(0)
        elif arr.size % count:
            problems.append(f"{key}: {arr.size} values do not split into {count} steps")
            return arr
        else:
            per = arr.size // count
            out = arr.reshape(count) if per == 1 and shape is None else arr.reshape(count, per)
    else:
        out = arr
        if shape is None and arr.size == 1:
            out = arr.reshape(())
    if dt is not None and out.dtype != dt:
        out = out.astype(dt)
    if out.ndim == 0:
        return out[()]  # numpy scalar
    return out


def _step_count(example: Mapping[str, Any], step_keys: list[str], specs: dict[str, dict]) -> int:
    """T = len(steps/is_first); else inferred from a key whose per-step size is known."""
    if "steps/is_first" in example:
        return len(example["steps/is_first"])
    for k in step_keys:
        spec = specs.get(k)
        if spec and spec.get("shape") is not None and -1 not in spec["shape"]:
            per = 1 if spec["kind"] in ("image", "text") or spec["encoding"] != "none" else int(
                np.prod(spec["shape"], dtype=np.int64))
            if per > 0:
                return len(example[k]) // per
    lists = [len(example[k]) for k in step_keys if isinstance(example[k], list)]
    if lists:
        return lists[0]
    return min((len(example[k]) for k in step_keys), default=0)


def rlds_episode(example: Mapping[str, Any], features_json: Mapping | str | os.PathLike | None = None) -> dict:
    """Split one parsed RLDS episode Example into per-step arrays.

    Returns::

        {"num_steps": T,
         "steps": {"action": (T, 7) float32, "observation/state": (T, 7) float32,
                   "observation/image_0": [T JPEG bytes], "language_instruction": [T str],
                   "is_first": (T,) bool, ...},
         "episode_metadata": {"file_path": str, "episode_id": np.int32, ...}}

    T is ``len(steps/is_first)`` (else inferred from another steps/ key). With
    `features_json` (TFDS features.json as a dict, or its path) per-step values are reshaped to
    (T, *shape) and cast to the declared dtype (TFDS stores bool/int32 as int64); Text features
    become str, Image features stay encoded bytes (blank cameras included, as stored). Without
    it, numeric keys become (T,) or (T, k) and UTF-8 bytes that are not images become str.
    Keys of ``episode_metadata/`` lose the prefix; other non-step keys keep their full name.
    Raises `EpisodeError` when a steps/ key does not split into T steps.
    """
    if features_json is not None and not isinstance(features_json, Mapping):
        features_json = load_features_json(features_json)
    specs = flatten_features_json(features_json) if features_json is not None else {}

    step_keys = [k for k in example if k.startswith("steps/")]
    count = _step_count(example, step_keys, specs)

    problems: list[str] = []
    meta: dict[str, Any] = {}
    for key, value in example.items():
        if key.startswith("steps/"):
            continue
        name = key[len("episode_metadata/"):] if key.startswith("episode_metadata/") else key
        meta[name] = _convert(key, value, None, specs.get(key), problems)
    steps: dict[str, Any] = {}
    for key in step_keys:
        steps[key[len("steps/"):]] = _convert(key, example[key], count, specs.get(key), problems)
    if problems:
        ep = meta.get("episode_id", meta.get("file_path", "?"))
        raise EpisodeError(str(ep), problems)
    return {"num_steps": count, "steps": steps, "episode_metadata": meta}


def read_rlds_episodes(path: str | os.PathLike, features_json: Mapping | str | os.PathLike | None = None,
                       verify: bool = True) -> Iterator[dict]:
    """Yield `rlds_episode` of every Example in one RLDS TFRecord shard.

    If `features_json` is None, ``features.json`` next to the shard is used when present.
    """
    path = Path(path)
    if features_json is None and (path.parent / "features.json").is_file():
        features_json = path.parent / "features.json"
    if features_json is not None and not isinstance(features_json, Mapping):
        features_json = load_features_json(features_json)
    for example in read_examples(path, verify=verify):
        yield rlds_episode(example, features_json)
