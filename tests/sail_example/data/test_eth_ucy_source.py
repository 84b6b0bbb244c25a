"""EthUcySource on a tiny text fixture written here (and a smoke test on the shared copy)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from examples.sail.data.eth_ucy import FUTURE, OBSERVED, EthUcySource, read_tracks, read_windows

SHARED = Path(__file__).resolve().parents[4] / "shared" / "data" / "eth_ucy"


def write_fixture(folder: Path) -> Path:
    """Ped 1 walks +x for 25 steps, ped 2 walks +y for 20, ped 3 appears at frames 50-100."""
    lines = []
    for step in range(25):
        frame = 10 * step
        lines.append(f"{frame}\t1.0\t{0.5 * step}\t0.0")
        if step < 20:
            lines.append(f"{frame}\t2.0\t3.0\t{0.4 * step}")
        if 5 <= step <= 10:
            lines.append(f"{frame}\t3.0\t-1.0\t-1.0")
    folder.mkdir(parents=True)
    path = folder / "tiny.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_every_fully_observed_pedestrian_window_is_a_target(tmp_path: Path) -> None:
    windows = read_windows(write_fixture(tmp_path / "eth" / "test"))
    # ped 1: starts 0..50 (6 windows of 20 steps in 25); ped 2: start 0 only; ped 3: never
    pairs = sorted(zip(windows.agent_id.tolist(), windows.start_frame.tolist(), strict=True))
    assert pairs == [(1, 0), (1, 10), (1, 20), (1, 30), (1, 40), (1, 50), (2, 0)]
    assert windows.history.shape == (7, OBSERVED, 2)
    assert windows.future.shape == (7, FUTURE, 2)


def test_history_and_future_are_the_annotated_positions(tmp_path: Path) -> None:
    windows = read_windows(write_fixture(tmp_path / "eth" / "test"))
    pairs = list(zip(windows.agent_id.tolist(), windows.start_frame.tolist(), strict=True))
    row = pairs.index((1, 20))
    expected = torch.tensor([[0.5 * step, 0.0] for step in range(2, 22)])
    torch.testing.assert_close(windows.history[row], expected[:OBSERVED])
    torch.testing.assert_close(windows.future[row], expected[OBSERVED:])


def test_neighbours_are_everyone_else_seen_in_the_window_with_masks(tmp_path: Path) -> None:
    windows = read_windows(write_fixture(tmp_path / "eth" / "test"))
    row = windows.agent_id.tolist().index(2)  # ped 2's only window, frames 0..190
    valid = windows.neighbours_valid[row]
    seen = valid.any(dim=1)
    assert int(seen.sum()) == 2  # ped 1 (always) and ped 3 (frames 50..100)
    counts = sorted(valid[seen].sum(dim=1).tolist())
    assert counts == [6, 20]
    assert (windows.neighbours[row][~valid] == 0).all()  # padding is zeros


def test_agent_frame_puts_the_current_position_at_the_origin_heading_along_x(
    tmp_path: Path,
) -> None:
    windows = read_windows(write_fixture(tmp_path / "eth" / "test")).to_agent_frame()
    row = windows.agent_id.tolist().index(2)  # ped 2 walks along +y in the world
    assert torch.allclose(windows.history[row, -1], torch.zeros(2), atol=1e-6)
    step = windows.history[row, -1] - windows.history[row, -2]
    assert step[0] > 0 and abs(float(step[1])) < 1e-6
    assert math.isclose(float(windows.future[row, 0, 0]), 0.4, rel_tol=1e-5)
    # distances between agents are preserved by the change of frame
    world = read_windows(tmp_path / "eth" / "test" / "tiny.txt")
    valid = world.neighbours_valid[row]
    gap_world = torch.linalg.vector_norm(
        world.neighbours[row] - torch.cat([world.history[row], world.future[row]]), dim=-1
    )
    gap_local = torch.linalg.vector_norm(
        windows.neighbours[row] - torch.cat([windows.history[row], windows.future[row]]), dim=-1
    )
    torch.testing.assert_close(gap_world[valid], gap_local[valid], atol=1e-5, rtol=1e-5)


def test_tracks_are_each_pedestrians_annotations_in_frame_order(tmp_path: Path) -> None:
    path = write_fixture(tmp_path / "eth" / "test")
    shuffled = path.read_text().splitlines()[::-1]  # the file order must not matter
    path.write_text("\n".join(shuffled) + "\n")
    tracks = read_tracks(path)
    assert [len(track) for track in tracks] == [25, 20, 6]
    torch.testing.assert_close(
        torch.from_numpy(tracks[0][:, 0]), 0.5 * torch.arange(25, dtype=torch.float64)
    )
    assert (tracks[2] == -1.0).all()


def test_source_reads_every_file_of_a_split(tmp_path: Path) -> None:
    write_fixture(tmp_path / "hotel" / "val")
    windows = EthUcySource(tmp_path, "hotel", "val").windows()
    assert len(windows) == 7 and set(windows.source) == {"tiny.txt"}


def test_a_window_is_a_scene_and_keys_name_each_pedestrian(tmp_path: Path) -> None:
    path = write_fixture(tmp_path / "hotel" / "val")
    path.with_name("two.txt").write_text(path.read_text())  # windows numbered across files
    source = EthUcySource(tmp_path, "hotel", "val")
    windows, samples = source.windows(), source.samples()
    assert len(samples) == 14 and len(torch.unique(samples.scene)) == 12  # 6 windows a file
    for i in range(len(windows)):
        for j in range(len(windows)):
            same = (windows.source[i], int(windows.start_frame[i])) == (
                windows.source[j],
                int(windows.start_frame[j]),
            )
            assert same == bool(windows.window[i] == windows.window[j])
    assert torch.equal(samples.scene, windows.window)
    # the window of frames 0..190 holds ped 1 and ped 2 as targets, each the other's neighbour
    first = [i for i in range(7) if windows.start_frame[i] == 0]
    one, two = (first[0], first[1]) if windows.agent_id[first[0]] == 1 else (first[1], first[0])
    assert int(samples.agent_keys[one, 0]) in samples.agent_keys[two, 1:].tolist()
    assert int(samples.agent_keys[two, 0]) in samples.agent_keys[one, 1:].tolist()
    # neighbour ids follow the kept neighbours: ped 3 (-1 where a slot is empty)
    row = windows.agent_id.tolist().index(2)
    assert sorted(windows.neighbour_id[row].tolist()) == [1, 3]
    assert (samples.agent_keys[:7] < samples.agent_keys[7:].clamp(min=0).max()).all()


@pytest.mark.parametrize(
    ("scene", "split", "error"),
    [
        ("mars", "test", ValueError),
        ("eth", "dev", ValueError),
        ("zara1", "train", FileNotFoundError),
    ],
)
def test_bad_scene_split_or_missing_folder_raise(
    tmp_path: Path, scene: str, split: str, error: type[Exception]
) -> None:
    with pytest.raises(error):
        EthUcySource(tmp_path, scene, split)


@pytest.mark.skipif(
    not SHARED.is_dir(), reason="the shared ETH/UCY copy is not next to the checkout"
)
def test_the_shared_eth_test_split_loads() -> None:
    windows = EthUcySource(SHARED, "eth", "test").windows()
    assert len(windows) > 100
    assert torch.isfinite(windows.history).all() and torch.isfinite(windows.future).all()


def _literal_windows(path: Path) -> list[tuple]:
    """Every target window of a file, one at a time: (start frame, target id, its 20
    positions, then per neighbour in id order: its id, 20 positions and 20 flags)."""
    rows = np.loadtxt(path, ndmin=2)
    frames = sorted(set(rows[:, 0].tolist()))
    gaps = [b - a for a, b in itertools.pairwise(frames)]
    step = min(set(gaps), key=lambda gap: (-gaps.count(gap), gap)) if gaps else 1.0
    where: dict[tuple[float, float], tuple[float, float]] = {}
    for frame, person, x, y in rows:
        where[(frame, person)] = (x, y)  # a repeated row: the last one
    people = sorted(set(rows[:, 1].tolist()))
    out = []
    for start in frames:
        wanted = [start + step * k for k in range(OBSERVED + FUTURE)]
        if not all(frame in frames for frame in wanted):
            continue
        for target in people:
            if not all((frame, target) in where for frame in wanted):
                continue
            others = []
            for other in people:
                flags = [(frame, other) in where for frame in wanted]
                if other != target and any(flags):
                    track = [where.get((frame, other), (0.0, 0.0)) for frame in wanted]
                    others.append((int(other), track, flags))
            out.append((int(start), int(target), [where[(f, target)] for f in wanted], others))
    return out


def _as_literal(windows) -> list[tuple]:
    out = []
    for i in range(len(windows)):
        track = torch.cat([windows.history[i], windows.future[i]]).tolist()
        others = []
        for slot in range(windows.neighbours.shape[1]):
            if windows.neighbour_id[i, slot] >= 0:
                others.append(
                    (
                        int(windows.neighbour_id[i, slot]),
                        windows.neighbours[i, slot].tolist(),
                        windows.neighbours_valid[i, slot].tolist(),
                    )
                )
        out.append((int(windows.start_frame[i]), int(windows.agent_id[i]), track, others))
    return out


def test_windows_equal_a_literal_reading_with_gaps_and_repeated_rows(tmp_path: Path) -> None:
    path = write_fixture(tmp_path / "eth" / "test")
    lines = path.read_text().splitlines()
    lines = [line for line in lines if not line.startswith("240\t")]  # a missing frame
    lines += ["55\t1.0\t9.0\t9.0", "30\t2.0\t7.0\t7.0"]  # off-grid frame, repeated row
    path.write_text("\n".join(lines) + "\n")
    windows = read_windows(path)
    expected = _literal_windows(path)
    got = _as_literal(windows)
    assert len(got) == len(expected) > 0
    for mine, literal in zip(sorted(got), sorted(expected), strict=True):
        assert mine[:2] == literal[:2]
        torch.testing.assert_close(torch.tensor(mine[2]), torch.tensor(literal[2]).float())
        assert [other[0] for other in mine[3]] == [other[0] for other in literal[3]]
        for (_, track, flags), (_, literal_track, literal_flags) in zip(
            mine[3], literal[3], strict=True
        ):
            assert flags == literal_flags
            torch.testing.assert_close(torch.tensor(track), torch.tensor(literal_track).float())


@pytest.mark.skipif(
    not SHARED.is_dir(), reason="the shared ETH/UCY copy is not next to the checkout"
)
def test_windows_of_a_real_file_equal_the_literal_reading() -> None:
    path = SHARED / "hotel" / "val" / "crowds_zara01_val.txt"
    got, expected = sorted(_as_literal(read_windows(path))), sorted(_literal_windows(path))
    assert len(got) == len(expected) > 100
    for mine, literal in zip(got, expected, strict=True):
        assert mine[:2] == literal[:2]
        assert [other[0] for other in mine[3]] == [other[0] for other in literal[3]]
        torch.testing.assert_close(torch.tensor(mine[2]), torch.tensor(literal[2]).float())
