"""ETH/UCY pedestrian windows in the standard leave-one-scene-out layout.

The layout is ``ROOT/SCENE/{train,val,test}/*.txt`` with tab-separated rows
``frame ped_id x y`` (metres, world frame), annotated every 10 frames = 0.4 s.
A window is 8 observed + 12 future annotation steps (3.2 s + 4.8 s); every
pedestrian present at all 20 steps of a window is a target (Social-GAN's
rule), and every other pedestrian seen at any of its steps is a neighbour.
A window is a scene: its targets share their agents (`AgentSamples.scene`,
`AgentSamples.agent_keys`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .samples import AgentSamples, keep_nearest, to_frame

__all__ = [
    "DT",
    "FUTURE",
    "OBSERVED",
    "SCENES",
    "SPLITS",
    "EthUcySource",
    "TrajectoryWindows",
    "read_tracks",
    "read_windows",
]

OBSERVED, FUTURE, DT = 8, 12, 0.4
SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
_PEOPLE = 2**20  # an agent's key is its window * _PEOPLE + its pedestrian id
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class TrajectoryWindows:
    """A batch of target windows with their neighbours; positions in metres.

    Attributes
    ----------
    history : Tensor
        ``(N, 8, 2)`` observed positions of the targets.
    future : Tensor
        ``(N, 12, 2)`` future positions.
    neighbours : Tensor
        ``(N, A, 20, 2)`` positions of up to ``A`` neighbours over the whole window
        (zeros where absent).
    neighbours_valid : Tensor
        ``(N, A, 20)`` bool, True where a neighbour is annotated.
    start_frame : Tensor
        ``(N,)`` int64 first frame of each window.
    agent_id : Tensor
        ``(N,)`` int64 pedestrian id of each target.
    source : tuple[str, ...]
        File name of each window.
    neighbour_id : Tensor
        ``(N, A)`` int64 pedestrian id of each neighbour, -1 where there is none.
    window : Tensor
        ``(N,)`` int64 the window of each target, counted from ``first_window`` in file
        order (targets of one window share their neighbours).
    """

    history: Tensor
    future: Tensor
    neighbours: Tensor
    neighbours_valid: Tensor
    start_frame: Tensor
    agent_id: Tensor
    source: tuple[str, ...]
    neighbour_id: Tensor
    window: Tensor

    def __len__(self) -> int:
        return self.history.shape[0]

    def to_agent_frame(self) -> TrajectoryWindows:
        """The same windows in each target's frame: origin at its current (last observed)
        position, heading along +x (the direction of its last observed step; a target that
        did not move keeps the world orientation)."""
        origin, heading = self.history[:, -1], self.heading()
        neighbours = to_frame(self.neighbours, origin, heading) * self.neighbours_valid[..., None]
        return TrajectoryWindows(
            to_frame(self.history, origin, heading),
            to_frame(self.future, origin, heading),
            neighbours,
            self.neighbours_valid,
            self.start_frame,
            self.agent_id,
            self.source,
            self.neighbour_id,
            self.window,
        )

    def heading(self) -> Tensor:
        """``(N,)`` the direction of each target's last observed step (0 if it did not move)."""
        step = self.history[:, -1] - self.history[:, -2]
        moving = torch.linalg.vector_norm(step, dim=-1) > 1e-6
        return torch.where(moving, torch.atan2(step[:, 1], step[:, 0]), 0.0)

    def to_samples(self, max_neighbours: int = 16) -> AgentSamples:
        """The example's batch format (agent frame), keeping the ``max_neighbours`` nearest
        neighbours (see `keep_nearest`)."""
        local = self.to_agent_frame()
        track = torch.cat([local.history, local.future], dim=1)
        track_valid = torch.ones(track.shape[:2], dtype=torch.bool)
        neighbours, neighbours_valid, kept = keep_nearest(
            track, track_valid, local.neighbours, local.neighbours_valid, max_neighbours, OBSERVED
        )
        ids = torch.cat([self.agent_id.unsqueeze(1), self.neighbour_id.gather(1, kept)], dim=1)
        keys = torch.where(ids >= 0, self.window.unsqueeze(1) * _PEOPLE + ids, -1)
        tokens = tuple(
            f"{name}:{frame}:{agent}"
            for name, frame, agent in zip(
                self.source, self.start_frame.tolist(), self.agent_id.tolist(), strict=True
            )
        )
        return AgentSamples(
            local.history,
            track_valid[:, :OBSERVED],
            local.future,
            track_valid[:, OBSERVED:],
            neighbours,
            neighbours_valid,
            self.history[:, -1],
            self.heading(),
            DT,
            tokens,
            scene=self.window,
            agent_keys=keys,
        )


class EthUcySource:
    """The windows of one leave-one-scene-out split.

    Parameters
    ----------
    root : str or Path
        The folder holding ``eth/``, ``hotel/``, ``univ/``, ``zara1/``, ``zara2/``.
    scene : str
        The left-out scene whose split to read (one of `SCENES`).
    split : str
        ``"train"``, ``"val"`` or ``"test"``.

    Examples
    --------
    >>> source = EthUcySource("path/to/eth_ucy", "eth", "test")  # doctest: +SKIP
    >>> windows = source.windows().to_agent_frame()  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, scene: str, split: str) -> None:
        if scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.folder = Path(root) / scene / split
        if not self.folder.is_dir():
            raise FileNotFoundError(f"no ETH/UCY split folder at {self.folder}")
        self.files = sorted(self.folder.glob("*.txt"))
        if not self.files:
            raise FileNotFoundError(f"no .txt files in {self.folder}")

    def samples(self, max_neighbours: int = 16) -> AgentSamples:
        """Every target window of the split in the example's batch format (one file at a
        time: a file's windows are only as wide as its most crowded one)."""
        return AgentSamples.concatenate([part.to_samples(max_neighbours) for part in self._parts()])

    def windows(self) -> TrajectoryWindows:
        """Every target window of every file of the split, in world coordinates."""
        parts = self._parts()
        width = max(part.neighbours.shape[1] for part in parts)
        return TrajectoryWindows(
            torch.cat([part.history for part in parts]),
            torch.cat([part.future for part in parts]),
            torch.cat([_pad_neighbours(part.neighbours, width) for part in parts]),
            torch.cat([_pad_neighbours(part.neighbours_valid, width) for part in parts]),
            torch.cat([part.start_frame for part in parts]),
            torch.cat([part.agent_id for part in parts]),
            sum((part.source for part in parts), ()),
            torch.cat([_pad_neighbours(part.neighbour_id, width, -1) for part in parts]),
            torch.cat([part.window for part in parts]),
        )

    def _parts(self) -> list[TrajectoryWindows]:
        """The windows of each file, numbered across the files."""
        parts, first = [], 0
        for path in self.files:
            part = read_windows(path, first)
            parts.append(part)
            first = int(part.window.max()) + 1 if len(part) else first
        return parts


def _read_rows(path: Path) -> np.ndarray:
    """``(R, 4)`` rows ``frame, ped_id, x, y`` of one file."""
    rows = np.loadtxt(path, ndmin=2)
    if rows.shape[1] != 4:
        raise ValueError(f"{path} must have 4 columns (frame, ped_id, x, y), got {rows.shape[1]}")
    return rows


def read_tracks(path: str | Path) -> list[np.ndarray]:
    """Every pedestrian's annotated positions in one file, ``(L_i, 2)`` each, in frame order.

    Gaps in a pedestrian's annotation are not filled: the track is its annotations one
    after the other (how the constant-velocity paper's code reads the same files).
    """
    rows = _read_rows(Path(path))
    rows = rows[np.lexsort((rows[:, 0], rows[:, 1]))]  # by pedestrian, then by frame
    starts = np.unique(rows[:, 1], return_index=True)[1]
    return [track[:, 2:] for track in np.split(rows, starts[1:])] if len(rows) else []


def read_windows(path: str | Path, first_window: int = 0) -> TrajectoryWindows:
    """The target windows of one ETH/UCY text file (see the module docstring), the windows
    numbered from ``first_window``."""
    path = Path(path)
    rows = _read_rows(path)
    frames = np.unique(rows[:, 0])
    steps = Counter(np.diff(frames).tolist())
    frame_step = min(steps, key=lambda step: (-steps[step], step)) if steps else 1.0
    people = np.unique(rows[:, 1])
    if len(people) and people.max() >= _PEOPLE:
        raise ValueError(f"{path}: pedestrian ids must be below {_PEOPLE}")
    # dense (frame, person) grid of positions and presence; a repeated row: the last one
    frame_of, person_of = np.searchsorted(frames, rows[:, 0]), np.searchsorted(people, rows[:, 1])
    cell = frame_of * len(people) + person_of
    last = len(cell) - 1 - np.unique(cell[::-1], return_index=True)[1]
    grid = np.zeros((len(frames), len(people), 2), dtype=np.float32)
    present = np.zeros((len(frames), len(people)), dtype=bool)
    grid[frame_of[last], person_of[last]] = rows[last, 2:4]
    present[frame_of[last], person_of[last]] = True

    # the windows whose 20 frames are all annotated, every frame_step apart
    length = OBSERVED + FUTURE
    wanted = frames[:, None] + frame_step * np.arange(length)
    index = np.minimum(np.searchsorted(frames, wanted), max(len(frames) - 1, 0))
    complete = (frames[index] == wanted).all(axis=1) if len(frames) else np.zeros(0, bool)
    blocks = []
    for start in np.flatnonzero(complete):
        window_present = present[index[start]]  # (20, P)
        targets = np.flatnonzero(window_present.all(axis=0))
        if not len(targets):
            continue
        seen = np.flatnonzero(window_present.any(axis=0))
        # each target's neighbours: everyone else seen, in the order of their ids
        others = np.broadcast_to(seen, (len(targets), len(seen)))
        others = others[others != targets[:, None]].reshape(len(targets), len(seen) - 1)
        tracks = grid[index[start]]  # (20, P, 2)
        blocks.append(
            (
                tracks[:, targets].transpose(1, 0, 2),  # (T, 20, 2)
                tracks[:, others].transpose(1, 2, 0, 3),  # (T, S - 1, 20, 2)
                window_present[:, others].transpose(1, 2, 0),  # (T, S - 1, 20)
                people[others].astype(np.int64),
                np.full(len(targets), frames[start]),
                people[targets].astype(np.int64),
            )
        )
    count = sum(len(block[0]) for block in blocks)
    width = max((block[1].shape[1] for block in blocks), default=0)
    track = np.zeros((count, length, 2), dtype=np.float32)
    neighbours = np.zeros((count, width, length, 2), dtype=np.float32)
    neighbours_valid = np.zeros((count, width, length), dtype=bool)
    neighbour_id = np.full((count, width), -1, dtype=np.int64)
    starts, ids = np.zeros(count, dtype=np.int64), np.zeros(count, dtype=np.int64)
    windows = np.zeros(count, dtype=np.int64)
    row = 0
    for number, (own, other, valid, other_id, start_frame, target_id) in enumerate(blocks):
        rows_here = slice(row, row + len(own))
        track[rows_here] = own
        neighbours[rows_here, : other.shape[1]] = other
        neighbours_valid[rows_here, : other.shape[1]] = valid
        neighbour_id[rows_here, : other.shape[1]] = other_id
        starts[rows_here], ids[rows_here] = start_frame.astype(np.int64), target_id
        windows[rows_here] = first_window + number
        row += len(own)
    return TrajectoryWindows(
        torch.from_numpy(track[:, :OBSERVED].copy()),
        torch.from_numpy(track[:, OBSERVED:].copy()),
        torch.from_numpy(neighbours * neighbours_valid[..., None]),
        torch.from_numpy(neighbours_valid),
        torch.from_numpy(starts),
        torch.from_numpy(ids),
        (path.name,) * count,
        torch.from_numpy(neighbour_id),
        torch.from_numpy(windows),
    )


def _pad_neighbours(tensor: Tensor, width: int, value: int = 0) -> Tensor:
    """Pad the neighbour axis (dim 1) with ``value`` (zeros / False) up to ``width``."""
    missing = width - tensor.shape[1]
    if missing == 0:
        return tensor
    shape = (tensor.shape[0], missing, *tensor.shape[2:])
    return torch.cat([tensor, tensor.new_full(shape, value)], dim=1)
