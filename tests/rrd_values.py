"""Reads the values back out of an .rrd file with Rerun's own reader (`rerun.chunk.RrdReader`):
entity path -> list of rows, each {timeline: value, component: decoded value}, in log order.

Decoded: images (DepthImage, SegmentationImage, Image) -> numpy H x W (x C) of their channel type;
EncodedImage -> RGB uint8 (cv2); Tensor / BarChart tensors -> numpy of their shape; positions ->
N x D float arrays; colours -> N x 4 uint8 RGBA; anything else -> the arrow value as Python.
"""
from typing import Dict, List

import numpy as np

# rerun's ChannelDatatype codes
DTYPES = {6: np.uint8, 7: np.int8, 8: np.uint16, 9: np.int16, 10: np.uint32, 11: np.int32, 12: np.uint64,
          13: np.int64, 33: np.float16, 34: np.float32, 35: np.float64}
TIMELINES = ("step", "epoch", "frame")


def _rgba(packed) -> np.ndarray:
    a = np.asarray(packed, np.uint32).reshape(-1)
    return np.stack([(a >> 24) & 255, (a >> 16) & 255, (a >> 8) & 255, a & 255], 1).astype(np.uint8)


def _tensor(t) -> np.ndarray:
    return np.asarray(t["buffer"]).reshape([int(s) for s in t["shape"]])


def _image(buf, fmt) -> np.ndarray:
    raw = np.asarray(buf, np.uint8).tobytes()
    h, w = int(fmt["height"]), int(fmt["width"])
    if fmt.get("channel_datatype") is not None:
        a = np.frombuffer(raw, DTYPES[int(fmt["channel_datatype"])])
    else:
        a = np.frombuffer(raw, np.uint8)
    return a.reshape(h, w, -1).squeeze(-1) if a.size != h * w else a.reshape(h, w)


def read_values(path) -> Dict[str, List[Dict[str, object]]]:
    import cv2
    from rerun.chunk import RrdReader

    out: Dict[str, List[Dict[str, object]]] = {}
    for ch in RrdReader(str(path)).stream():
        rb = ch.to_record_batch()
        cols = {n: rb.column(n).to_pylist() for n in rb.schema.names}
        for r in range(rb.num_rows):
            row = {k: cols[k][r] for k in TIMELINES if k in cols}
            for name, vals in cols.items():
                if ":" not in name or vals[r] is None:
                    continue
                v = vals[r]
                arch, comp = name.split(":", 1)
                if comp == "buffer":
                    v = _image(v[0], cols[f"{arch}:format"][r][0])
                elif comp == "blob":
                    v = cv2.imdecode(np.asarray(v[0], np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
                elif comp in ("data", "values", "abscissa"):
                    v = _tensor(v[0])
                elif comp in ("positions", "origins", "vectors", "translation", "widths", "depth_range"):
                    v = np.asarray(v, np.float64)
                elif comp in ("colors", "color"):
                    v = _rgba(v)
                row[name] = v
            out.setdefault(ch.entity_path, []).append(row)
    return out


def last(values, entity, component):
    """The component's value in the entity's last row that has it."""
    rows = [r for r in values.get(entity, []) if component in r]
    assert rows, f"{entity} has no {component}; entities: {sorted(values)[:30]}..."
    return rows[-1][component]
