"""The ETH/UCY scenes: where the data lives, which files make each scene, and scene extras.

The recordings are not shipped with the package. Point the environment variable
``GSC_DATA_ROOT`` (or the ``root`` argument) at the folder that holds ``eth_ucy/``::

    <root>/eth_ucy/processed/*.txt            benchmark files, frame ped_id x y
    <root>/eth_ucy/{eth,hotel}/obsmat.txt     original ETH annotations
    <root>/eth_ucy/{eth,hotel}/destinations.txt, groups.txt, H.txt, map.png

Scene choices (see :data:`SCENES`):

* ``eth`` reads the original ``eth/obsmat.txt`` (0.4 s per annotation, 360 pedestrians), not
  ``processed/biwi_eth.txt``, which was resampled onto frame numbers stepping by 10 instead of 6
  and therefore runs about 1.67x too fast when read at 0.4 s per row.
* ``hotel`` reads ``processed/biwi_hotel.txt`` (389 pedestrians), the benchmark file everyone
  reports on. It is ``hotel/obsmat.txt`` rounded to centimetres without pedestrian 314 (one row);
  its time base is already right (frames step by 10 at 25 fps).
* ``univ`` = students001 + students003, ``zara1``, ``zara2``; ``zara3`` and ``uni_examples`` are
  training-only extras in the usual leave-one-scene-out protocol.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .logs import LogSpec, load_logs
from .readers import _iter_lines, _number
from .tracks import LogFormatError, Recording

__all__ = [
    "DATA_ROOT_ENV",
    "SCENES",
    "TEST_SCENES",
    "EXTRA_SCENES",
    "data_root",
    "find_data_root",
    "scene_files",
    "load_scene",
    "eth_ucy_logs",
    "leave_one_out",
    "load_destinations",
    "load_groups",
    "load_homography",
    "obstacle_map",
]

#: Environment variable naming the folder that holds ``eth_ucy/``.
DATA_ROOT_ENV = "GSC_DATA_ROOT"

#: Files of each scene, relative to ``<root>/eth_ucy/``.
SCENES: dict[str, list[str]] = {
    "eth": ["eth/obsmat.txt"],
    "hotel": ["processed/biwi_hotel.txt"],
    "univ": ["processed/students001.txt", "processed/students003.txt"],
    "zara1": ["processed/crowds_zara01.txt"],
    "zara2": ["processed/crowds_zara02.txt"],
    "zara3": ["processed/crowds_zara03.txt"],
    "uni_examples": ["processed/uni_examples.txt"],
}

#: The five test scenes of leave-one-scene-out.
TEST_SCENES: tuple[str, ...] = ("eth", "hotel", "univ", "zara1", "zara2")

#: Scenes used only for training / validation.
EXTRA_SCENES: tuple[str, ...] = ("zara3", "uni_examples")

_ETH_DIRS = ("eth", "hotel")

_HINT = f"set {DATA_ROOT_ENV} to the folder holding eth_ucy/"


def find_data_root(explicit: str | os.PathLike[str] | None = None) -> Path | None:
    """Like :func:`data_root` but returns ``None`` instead of raising (for test skips)."""
    try:
        return data_root(explicit)
    except FileNotFoundError:
        return None


def data_root(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The folder holding ``eth_ucy/``.

    Args:
        explicit: use this folder; otherwise the ``GSC_DATA_ROOT`` environment variable.

    Returns:
        the folder, with ``~`` expanded.

    Raises:
        FileNotFoundError: neither is given, or the folder has no ``eth_ucy/`` subfolder.
    """
    if explicit is not None:
        root, how = Path(explicit), "the given data root"
    else:
        env = os.environ.get(DATA_ROOT_ENV, "").strip()
        if not env:
            raise FileNotFoundError(f"ETH/UCY data not found: {DATA_ROOT_ENV} is not set; {_HINT}")
        root, how = Path(env), f"{DATA_ROOT_ENV}={env!r}"
    root = root.expanduser()
    if not (root / "eth_ucy").is_dir():
        raise FileNotFoundError(f"ETH/UCY data not found: {how} has no eth_ucy/ folder; {_HINT}")
    return root


def _check_scene(scene: str) -> None:
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; expected one of {list(SCENES)}")


def scene_files(scene: str, root: str | os.PathLike[str] | None = None) -> list[Path]:
    """Paths of the files that make up ``scene`` (see :data:`SCENES`)."""
    _check_scene(scene)
    base = data_root(root) / "eth_ucy"
    paths = [base / rel for rel in SCENES[scene]]
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"scene {scene!r}: missing file eth_ucy/{p.relative_to(base)}")
    return paths


def eth_ucy_logs(scenes: list[str] | tuple[str, ...], root: str | os.PathLike[str] | None = None) -> list[LogSpec]:
    """The ETH/UCY preset: one :class:`~gsc_torch.data.logs.LogSpec` per file of each scene.

    Each file is named ``"<scene>/<file stem>"`` (its group is the scene), read with its own
    reader (``obsmat`` for ``eth``, the four-column benchmark format at 25 frames per second for
    the others) and kept as annotated (every 0.4 s; ``resample=False``).
    """
    specs = []
    for scene in scenes:
        for p in scene_files(scene, root):
            name = f"{scene}/{p.stem}"
            if p.name == "obsmat.txt":
                specs.append(LogSpec(path=str(p), format="obsmat", name=name, resample=False))
            else:
                specs.append(LogSpec(path=str(p), format="eth_ucy", name=name, reader={"seconds_per_frame": 0.04}, resample=False))
    return specs


def load_scene(scene: str, root: str | os.PathLike[str] | None = None) -> list[Recording]:
    """Read every file of a scene (the :func:`eth_ucy_logs` preset through
    :func:`~gsc_torch.data.logs.load_logs`).

    Args:
        scene: one of :data:`SCENES`: ``eth``, ``hotel``, ``univ``, ``zara1``, ``zara2``,
            ``zara3``, ``uni_examples``.
        root: data root; default from ``GSC_DATA_ROOT``.

    Returns:
        One recording per file, named ``"<scene>/<file stem>"`` (for example
        ``"univ/students003"``), time in seconds with 0.4 s between annotations.
    """
    _check_scene(scene)
    return [rec for rec, _ in load_logs(eth_ucy_logs([scene], root), dt=0.4)]


def leave_one_out(test_scene: str, include_extras: bool = True) -> tuple[list[str], list[str]]:
    """Train and test scene names of the leave-one-scene-out protocol.

    Args:
        test_scene: one of :data:`TEST_SCENES`.
        include_extras: add ``zara3`` and ``uni_examples`` to the training scenes.

    Returns:
        ``(train_scenes, test_scenes)``, two lists of scene names.
    """
    if test_scene not in TEST_SCENES:
        raise ValueError(f"test scene must be one of {list(TEST_SCENES)}, got {test_scene!r}")
    train = [s for s in TEST_SCENES if s != test_scene]
    if include_extras:
        train += list(EXTRA_SCENES)
    return train, [test_scene]


def _eth_dir(scene: str, root: str | os.PathLike[str] | None) -> Path:
    if scene not in _ETH_DIRS:
        raise ValueError(f"scene {scene!r} has no ETH annotation folder; expected one of {list(_ETH_DIRS)}")
    return data_root(root) / "eth_ucy" / scene


def _read_float_table(path: Path, ncols: int) -> np.ndarray:
    rows = []
    for lineno, text in _iter_lines(path):
        f = text.split()
        if not f:
            continue
        if len(f) != ncols:
            raise LogFormatError(path, lineno, f"expected {ncols} fields, got {len(f)}")
        rows.append([_number(path, lineno, v, f"column {j + 1}") for j, v in enumerate(f)])
    if not rows:
        raise LogFormatError(path, None, "empty file: no data rows")
    return np.asarray(rows, dtype=np.float64)


def load_destinations(scene: str, root: str | os.PathLike[str] | None = None) -> np.ndarray:
    """The recorders' assumed destinations of a scene, ``destinations.txt``.

    ``eth`` lists 4 destinations near the edges of the walked area. ``hotel`` lists 24 rows that
    do not look like destinations of that scene: two have coordinates of about 1e5 m and the others
    lie outside the area the pedestrians walk in (x about -8.5 .. -5.6 m, against -3.3 .. 4.4 m
    for the tracks); check them before use.

    Args:
        scene: ``"eth"`` or ``"hotel"``.
        root: data root; default from ``GSC_DATA_ROOT``.

    Returns:
        ``(G x 2)`` world positions (x, y) in metres, as written in the file.
    """
    return _read_float_table(_eth_dir(scene, root) / "destinations.txt", 2)


def load_groups(scene: str, root: str | os.PathLike[str] | None = None) -> list[list[str]]:
    """Groups of people who walked together (``groups.txt``), as lists of agent ids.

    Args:
        scene: ``"eth"`` or ``"hotel"``.
        root: data root; default from ``GSC_DATA_ROOT``.

    Returns:
        agent ids as in :func:`load_scene` (``"5"``), one list per non-blank line.
    """
    path = _eth_dir(scene, root) / "groups.txt"
    groups = []
    for lineno, text in _iter_lines(path):
        f = text.split()
        if not f:
            continue
        ids = []
        for v in f:
            x = _number(path, lineno, v, "id")
            ids.append(str(int(x)) if x == int(x) else v)
        groups.append(ids)
    return groups


def load_homography(scene: str, root: str | os.PathLike[str] | None = None) -> np.ndarray:
    """``H.txt`` of an ETH scene: world ``[x, y, 1] ~ H @ [row, col, 1]`` of ``map.png`` pixels.

    The pixel order is (row, col), not (col, row): with that order every ``obsmat.txt`` sample of
    eth and hotel maps back into free space of ``map.png`` (between the eth entrance walls, on
    the hotel pavement), while (col, row) puts the eth tracks across the walls.

    Returns:
        ``(3 x 3)`` float64.
    """
    return _read_float_table(_eth_dir(scene, root) / "H.txt", 3)


def obstacle_map(scene: str, root: str | os.PathLike[str] | None = None, threshold: float = 0.5) -> np.ndarray:
    """Static obstacles of an ETH scene in world metres.

    Reads ``map.png`` (white = obstacle) and maps every occupied pixel centre through ``H.txt``
    (see :func:`load_homography` for the pixel order).

    Args:
        scene: ``"eth"`` or ``"hotel"``.
        root: data root; default from ``GSC_DATA_ROOT``.
        threshold: pixels brighter than this (on a 0..1 scale) are occupied.

    Returns:
        ``(K x 2)`` world positions (x, y) of occupied pixels, metres, float64.
    """
    import matplotlib.image as mpimg  # lazy: only this function needs matplotlib

    d = _eth_dir(scene, root)
    img = np.asarray(mpimg.imread(d / "map.png"), dtype=np.float64)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=-1)
    if img.max() > 1.0:
        img = img / 255.0
    H = load_homography(scene, root)
    rows, cols = np.nonzero(img > threshold)
    pix = np.stack([rows, cols, np.ones_like(rows)], axis=1).astype(np.float64)
    w = pix @ H.T
    return w[:, :2] / w[:, 2:3]
