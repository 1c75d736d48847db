"""The grid on disk: a ROS ``map_server`` pair (``map.yaml`` + binary PGM, trinary), a
greyscale PNG of its probabilities, and a reader of the map_server pair; no dependency."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec
from sensors.errors import MapFormatError

if TYPE_CHECKING:
    from diktiometric.sonmap.occupancy import OccupancyGrid

OCCUPIED_THRESH = 0.65  # map_server defaults
FREE_THRESH = 0.196
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205


def trinary_image(
    probability: np.ndarray,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
) -> np.ndarray:
    """uint8 image in map_server's trinary convention, top row = highest y (image order)."""
    img = np.full(probability.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[probability > occupied_thresh] = PGM_OCCUPIED
    img[probability < free_thresh] = PGM_FREE
    return np.ascontiguousarray(img[::-1])


def pgm_bytes(image: np.ndarray) -> bytes:
    """Binary PGM (P5) of a uint8 image."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape
    return f"P5\n{w} {h}\n255\n".encode() + img.tobytes()


def png_bytes(image: np.ndarray) -> bytes:
    """8-bit greyscale PNG of a uint8 image (zlib, no dependency)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + (chunk(b"IEND", b""))
    )


def probability_image(probability: np.ndarray) -> np.ndarray:
    """uint8 image, black = occupied, white = free, grey = 0.5; top row = highest y."""
    return np.ascontiguousarray(np.round(255.0 * (1.0 - probability[::-1])).astype(np.uint8))


def map_yaml_text(
    spec: GridSpec,
    image_name: str,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
) -> str:
    ox, oy = spec.origin_xy
    return (
        f"image: {image_name}\n"
        f"resolution: {spec.resolution_m:.6g}\n"
        f"origin: [{ox:.6g}, {oy:.6g}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {occupied_thresh:.6g}\n"
        f"free_thresh: {free_thresh:.6g}\n"
        "mode: trinary\n"
    )


def write_map_server(grid: OccupancyGrid, folder: str | Path, stem: str = "map") -> Path:
    """Write ``stem.yaml`` + ``stem.pgm`` (ROS map_server); returns the yaml path."""
    from diktiometric.results import write_bytes, write_text

    folder = Path(folder)
    write_bytes(folder / f"{stem}.pgm", pgm_bytes(trinary_image(grid.probability())))
    return write_text(folder / f"{stem}.yaml", map_yaml_text(grid.spec, f"{stem}.pgm"))


def write_png(grid: OccupancyGrid, path: str | Path) -> Path:
    """The grid's probabilities as a greyscale PNG (black occupied, white free)."""
    from diktiometric.results import write_bytes

    return write_bytes(path, png_bytes(probability_image(grid.probability())))


@dataclass(frozen=True)
class LoadedMap:
    spec: GridSpec
    image: np.ndarray  # uint8, image order (top row = highest y)
    occupied_thresh: float
    free_thresh: float
    negate: bool

    def occupancy(self) -> np.ndarray:
        """int8 grid [row, col] (row along +y): 1 occupied, 0 free, -1 unknown, after
        map_server's trinary rule p = (255 - v) / 255 (or v / 255 when negated)."""
        v = self.image[::-1].astype(float)
        p = v / 255.0 if self.negate else (255.0 - v) / 255.0
        out = np.full(p.shape, -1, dtype=np.int8)
        out[p > self.occupied_thresh] = 1
        out[p < self.free_thresh] = 0
        return out


def _read_pgm(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read the image: {exc.strerror}") from None
    tokens: list[bytes] = []
    i = 0
    while len(tokens) < 4:
        while i < len(data) and data[i : i + 1].isspace():
            i += 1
        if i < len(data) and data[i : i + 1] == b"#":
            while i < len(data) and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < len(data) and not data[j : j + 1].isspace():
            j += 1
        if j == i:
            raise MapFormatError(f"{path}: header: truncated PGM header")
        tokens.append(data[i:j])
        i = j
    if tokens[0] != b"P5":
        raise MapFormatError(f"{path}: header: expected a binary PGM (P5), got {tokens[0]!r}")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise MapFormatError(f"{path}: header: width, height and maxval must be integers") from None
    if maxval != 255 or w < 1 or h < 1:
        raise MapFormatError(f"{path}: header: need 8-bit (maxval 255) and a positive size")
    pixels = data[i + 1 : i + 1 + w * h]
    if len(pixels) != w * h:
        raise MapFormatError(f"{path}: data: {len(pixels)} pixel bytes, expected {w * h}")
    return np.frombuffer(pixels, dtype=np.uint8).reshape(h, w)


def read_map_server(yaml_path: str | Path) -> LoadedMap:
    """Read a map_server pair written by :func:`write_map_server` (flat ``key: value`` YAML,
    PGM image). Errors name the file and the field."""
    yaml_path = Path(yaml_path)
    try:
        lines = yaml_path.read_text().splitlines()
    except OSError as exc:
        raise MapFormatError(f"{yaml_path}: cannot read: {exc.strerror}") from None
    doc: dict[str, str] = {}
    for n, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if ":" not in text:
            raise MapFormatError(f"{yaml_path}:{n}: expected 'key: value', got {line!r}")
        key, value = (part.strip() for part in text.split(":", 1))
        doc[key] = value
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise MapFormatError(f"{yaml_path}: field '{key}': missing")

    def number(key: str, default: float | None = None) -> float:
        if key not in doc:
            if default is None:
                raise MapFormatError(f"{yaml_path}: field '{key}': missing")
            return default
        try:
            return float(doc[key])
        except ValueError:
            raise MapFormatError(
                f"{yaml_path}: field '{key}': not a number: {doc[key]!r}"
            ) from None

    origin_text = doc["origin"]
    if not (origin_text.startswith("[") and origin_text.endswith("]")):
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw]")
    try:
        origin = [float(v) for v in origin_text[1:-1].split(",")]
    except ValueError:
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw] numbers") from None
    if len(origin) != 3:
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw]")
    if origin[2] != 0.0:
        raise MapFormatError(
            f"{yaml_path}: field 'origin': a rotated map (yaw != 0) is not supported"
        )
    resolution = number("resolution")
    if not resolution > 0:
        raise MapFormatError(f"{yaml_path}: field 'resolution': must be positive")
    image = _read_pgm(yaml_path.parent / doc["image"])
    spec = GridSpec((origin[0], origin[1]), resolution, image.shape)
    return LoadedMap(
        spec,
        image,
        number("occupied_thresh", OCCUPIED_THRESH),
        number("free_thresh", FREE_THRESH),
        doc.get("negate", "0").strip() not in ("0", "false", "False"),
    )
