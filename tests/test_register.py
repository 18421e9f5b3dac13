"""`xspec register`: reading images, registering them, its outputs and its error messages."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from xspec.cli import main
from xspec.errors import UserError
from xspec.geometry import mean_corner_error
from xspec.register import MAX_PIXELS, OUTPUTS, crop_to_cells, implausibility, read_image

from .conftest import ROOT

PARAMS = str(ROOT / "params.yaml")
H_KNOWN = np.array([[0.95, 0.08, 12.0], [-0.06, 1.02, -8.0], [1e-4, -5e-5, 1.0]])


def _write(path: Path, image: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), image)
    return path


def _u8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 255), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def visible_pair(tmp_path_factory) -> tuple[Path, Path]:
    """A synthetic 240x320 visible image and its warp by H_KNOWN, as 8-bit PNG files."""
    from xspec.data.synthetic import FlightConditions, render_pair

    root = tmp_path_factory.mktemp("visible")
    image = render_pair(3, FlightConditions("noon", 12.0, "test", 1), 240, 320).optical
    warped = cv2.warpPerspective(image, H_KNOWN, (320, 240), borderMode=cv2.BORDER_REFLECT_101)
    return _write(root / "a.png", _u8(image)), _write(root / "b.png", _u8(warped))


def _run(capsys, *args: str | Path) -> tuple[int, str, str]:
    code = main(["register", *map(str, args)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


class TestReadImage:
    def test_8bit_png_is_scaled(self, tmp_path: Path) -> None:
        image = np.arange(256, dtype=np.uint8).reshape(16, 16)
        out = read_image(_write(tmp_path / "a.png", image))
        assert out.dtype == np.float32 and out.shape == (16, 16)
        np.testing.assert_allclose(out, image / 255.0, atol=1e-7)

    def test_16bit_radiometric_is_percentile_normalised(self, tmp_path: Path) -> None:
        raw = np.linspace(7000, 8000, 40 * 50).reshape(40, 50).astype(np.uint16)
        out = read_image(_write(tmp_path / "t.tif", raw))
        lo, hi = np.percentile(raw.astype(np.float64), [1, 99])
        np.testing.assert_allclose(out, np.clip((raw - lo) / (hi - lo), 0, 1), atol=1e-6)
        assert out.min() == 0.0 and out.max() == 1.0

    def test_float_tiff_in_unit_range_is_read_as_is(self, tmp_path: Path) -> None:
        image = np.random.default_rng(0).random((20, 30), dtype=np.float32)
        np.testing.assert_array_equal(read_image(_write(tmp_path / "f.tif", image)), image)

    def test_float_tiff_outside_unit_range_is_normalised(self, tmp_path: Path) -> None:
        kelvin = 280 + 20 * np.random.default_rng(0).random((20, 30), dtype=np.float32)
        out = read_image(_write(tmp_path / "k.tif", kelvin))
        assert out.min() == 0.0 and out.max() == 1.0

    def test_colour_becomes_grey(self, tmp_path: Path) -> None:
        bgr = np.zeros((16, 16, 3), np.uint8)
        bgr[..., 1] = 200
        out = read_image(_write(tmp_path / "c.png", bgr))
        expected = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) / 255.0
        assert out.shape == (16, 16)
        np.testing.assert_allclose(out, expected, atol=1e-7)

    def test_missing_and_garbage_files_name_the_file(self, tmp_path: Path) -> None:
        with pytest.raises(UserError, match="nope.png: no such image file"):
            read_image(tmp_path / "nope.png")
        (tmp_path / "junk.png").write_bytes(b"not an image")
        with pytest.raises(UserError, match="junk.png: not an image"):
            read_image(tmp_path / "junk.png")


def test_crop_to_cells_keeps_the_top_left() -> None:
    image = np.arange(21 * 35).reshape(21, 35)
    np.testing.assert_array_equal(crop_to_cells(image), image[:16, :32])


@pytest.mark.parametrize(
    ("homography", "words"),
    [
        (H_KNOWN, ""),
        (np.diag([-1.0, 1.0, 1.0]), "mirrors"),
        (np.diag([1e-3, 1e-3, 1.0]), "area"),
        (np.array([[1.0, 0, 0], [0, 1, 0], [-0.01, 0, 1]]), "horizon"),
        (np.array([[1.0, 2.0, 0], [0.5, 1.0, 0], [0, 0, 1]]), "collapses"),
    ],
)
def test_implausibility(homography: np.ndarray, words: str) -> None:
    reason = implausibility(homography, (240, 320))
    assert (words in reason) if words else reason == ""


def test_sift_recovers_a_known_homography(visible_pair, tmp_path: Path, capsys) -> None:
    a, b = visible_pair
    out = tmp_path / "out"
    code, stdout, err = _run(
        capsys, a, b, "--method", "sift", "--pipeline", "classical", "--params", PARAMS,
        "--out", out,
    )  # fmt: skip
    assert code == 0, err
    record = json.loads((out / "homography.json").read_text())
    truth = torch.from_numpy(H_KNOWN)[None]
    ace = mean_corner_error(torch.tensor([record["H"]]), truth, (240, 320))
    assert float(ace[0]) < 2.0
    assert record["method"] == "sift" and record["pipeline"] == "classical"
    assert record["n_inliers"] >= 4 and record["n_matches"] >= record["n_inliers"]
    assert record["inputs"]["thermal"]["path"] == str(a)
    assert "inliers" in stdout and str(out / "homography.json") in stdout
    overlay = cv2.imread(str(out / "overlay.png"))
    matches = cv2.imread(str(out / "matches.png"))
    assert overlay.shape == (240, 320, 3) and matches.shape == (240, 640, 3)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained, seeded MultiPoint: registration parity needs no skill."""
    from xspec.model.io import save_weights
    from xspec.model.network import MultiPoint

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_weights(path, MultiPoint(width=0.125, descriptor_dim=16))
    return path


@pytest.mark.parametrize("pipeline", ["classical", "weighted"])
def test_checkpoint_gives_the_evaluated_homography(
    small_study: dict, checkpoint: Path, pipeline: str, tmp_path: Path, capsys
) -> None:
    """On a protocol pair written as float32 TIFF, `xspec register` reproduces the
    evaluation's h_est."""
    from xspec.data.split import read_split
    from xspec.evaluation.predict import predict
    from xspec.evaluation.protocol import protocol_pairs
    from xspec.evaluation.score import score
    from xspec.methods import get_method
    from xspec.params import load_params
    from xspec.registration.interface import build_pipelines

    # The weighted case on the LO-RANSAC: on two 96 x 128 pairs the untrained network's soft
    # matches leave PROSAC (the test-time default) without an estimate, and parity needs one.
    raw = yaml.safe_load(small_study["params"].read_text())
    raw["evaluate"]["weighted"]["ransac"]["estimator"] = "lo_ransac"
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump(raw))
    params = load_params(params_file).evaluate
    split = read_split(small_study["split"])
    method = get_method("learned", checkpoint=checkpoint, name="tiny")
    pipelines = build_pipelines([pipeline], params)
    predictions = predict("tiny", method, pipelines, protocol_pairs(split.test, params))
    rows = score("tiny", predictions, params.thresholds)
    pairs = protocol_pairs(split.test, params)
    done = [(r, p) for r, p in zip(rows.registration, pairs, strict=True) if not r["failed"]]
    assert done, "the untrained network failed every test pair"
    row, pair = done[0]
    source = _write(tmp_path / "thermal.tif", pair.source.astype(np.float32))
    target = _write(tmp_path / "visible.tif", pair.target.astype(np.float32))
    out = tmp_path / "out"
    code, _, err = _run(
        capsys, source, target, "--method", checkpoint, "--pipeline", pipeline,
        "--params", params_file, "--out", out,
    )  # fmt: skip
    assert code == 0, err
    record = json.loads((out / "homography.json").read_text())
    expected = np.array([row[f"h_est_{i}"] for i in range(9)]).reshape(3, 3)
    np.testing.assert_allclose(np.array(record["H"]), expected, rtol=1e-9, atol=1e-9)
    assert (record["n_matches"], record["n_inliers"]) == (row["n_matches"], row["n_inliers"])


def test_learned_crops_to_multiples_of_8(checkpoint: Path, visible_pair, tmp_path: Path, capsys):
    a, b = visible_pair
    odd = [_write(tmp_path / f"{p.stem}.png", cv2.imread(str(p))[:237, :301]) for p in (a, b)]
    out = tmp_path / "out"
    code, _, err = _run(capsys, *odd, "--method", checkpoint, "--params", PARAMS, "--out", out)
    record = json.loads((out / "homography.json").read_text())
    assert record["pipeline"] == "weighted" and record["inputs"]["visible"]["shape"] == [237, 301]
    assert record["n_matches"] == (232 // 8) * (296 // 8)  # one soft keypoint per 8x8 window
    assert code == 0 or "failed" in err


class TestBadInputs:
    """Every user mistake: exit code 2 and one line naming the culprit."""

    def _fails(self, capsys, *args: str | Path) -> str:
        code, _, err = _run(capsys, *args, "--params", PARAMS)
        assert code == 2
        assert err.startswith("error: ") and err.count("\n") == 1
        return err

    def test_out_is_an_existing_file(self, visible_pair, tmp_path: Path, capsys) -> None:
        taken = tmp_path / "taken.txt"
        taken.write_text("mine")
        err = self._fails(capsys, *visible_pair, "--method", "sift", "--out", taken)
        assert f"--out {taken}: is a file, not a folder" in err
        assert taken.read_text() == "mine"

    def test_out_that_cannot_be_created(self, visible_pair, capsys) -> None:
        err = self._fails(capsys, *visible_pair, "--method", "sift", "--out", "/proc/xspec_out")
        assert "--out /proc/xspec_out" in err

    def test_missing_file(self, visible_pair, tmp_path: Path, capsys) -> None:
        missing = tmp_path / "missing.png"
        err = self._fails(capsys, missing, visible_pair[1], "--method", "sift", "--out", tmp_path)
        assert str(missing) in err

    def test_unreadable_file(self, visible_pair, tmp_path: Path, capsys) -> None:
        junk = tmp_path / "junk.tif"
        junk.write_bytes(b"\x00" * 100)
        err = self._fails(capsys, visible_pair[0], junk, "--method", "sift", "--out", tmp_path)
        assert str(junk) in err

    def test_too_small_image(self, visible_pair, tmp_path: Path, capsys) -> None:
        small = _write(tmp_path / "small.png", np.full((12, 40), 128, np.uint8))
        err = self._fails(capsys, small, visible_pair[1], "--method", "sift", "--out", tmp_path)
        assert str(small) in err and "too small" in err

    def test_too_small_for_the_network(self, checkpoint: Path, tmp_path: Path, capsys) -> None:
        small = _write(tmp_path / "small.png", np.full((15, 64), 128, np.uint8))
        args = (small, small, "--method", checkpoint, "--pipeline", "classical")
        err = self._fails(capsys, *args, "--out", tmp_path)
        assert str(small) in err and "15x64" in err

    def test_failed_estimate(self, tmp_path: Path, capsys) -> None:
        blank = [_write(tmp_path / f"{n}.png", np.zeros((64, 64), np.uint8)) for n in "tv"]
        out = tmp_path / "out"
        err = self._fails(capsys, *blank, "--method", "sift", "--out", out)
        assert str(blank[0]) in err and str(blank[1]) in err and "failed" in err
        record = json.loads((out / "homography.json").read_text())
        assert record["ok"] is False and record["H"] is None and record["reason"]
        assert (out / "matches.png").is_file() and not (out / "overlay.png").exists()

    def test_weighted_pipeline_with_a_baseline(self, visible_pair, tmp_path: Path, capsys):
        args = (*visible_pair, "--method", "orb", "--pipeline", "weighted", "--out", tmp_path)
        err = self._fails(capsys, *args)
        assert "weighted pipeline" in err and "'orb'" in err

    def test_weighted_pipeline_takes_images_of_different_sizes(
        self, checkpoint: Path, visible_pair, tmp_path: Path
    ) -> None:
        half = _write(tmp_path / "half.png", cv2.imread(str(visible_pair[1]))[:120, :160])
        out = tmp_path / "out"
        main(["register", str(visible_pair[0]), str(half), "--method", str(checkpoint),
              "--pipeline", "weighted", "--out", str(out)])  # fmt: skip
        record = json.loads((out / "homography.json").read_text())
        assert record["n_matches"] > 0 and record["ok"] in (True, False)

    def test_missing_checkpoint_and_unknown_method(self, visible_pair, tmp_path, capsys):
        gone = tmp_path / "gone.pt"
        err = self._fails(capsys, *visible_pair, "--method", gone, "--out", tmp_path)
        assert str(gone) in err
        err = self._fails(capsys, *visible_pair, "--method", "magic", "--out", tmp_path)
        assert "'magic'" in err and "sift" in err


def _blank_png(path: Path, height: int, width: int) -> Path:
    """A 1-bit all-black PNG written by hand: 30000x30000 pixels take 0.1 MB and under a second."""
    row, block = b"\x00" + bytes((width + 7) // 8), 1000  # filter byte "none", then the bits
    packer = zlib.compressobj(9)
    rows = [packer.compress(row * block) for _ in range(height // block)]
    idat = b"".join(rows) + packer.compress(row * (height % block)) + packer.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data)
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)  # 1-bit grey
    head = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
    path.write_bytes(head + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path


class TestImageSizeLimit:
    """Images over MAX_PIXELS are refused from their header: a 30000x30000 PNG of 0.1 MB used to
    be decoded (0.9 GB, then 3.6 GB as float32) and end in a MemoryError traceback."""

    def test_huge_png_is_refused_before_decoding(
        self, visible_pair, tmp_path: Path, capsys, monkeypatch
    ) -> None:
        huge = _blank_png(tmp_path / "huge.png", 30000, 30000)
        assert huge.stat().st_size < 2**20

        def no_decoding(*args: object) -> None:
            raise AssertionError("the huge image was decoded")

        monkeypatch.setattr(cv2, "imdecode", no_decoding)
        code, _, err = _run(capsys, huge, visible_pair[1], "--method", "sift", "--params",
                            PARAMS, "--out", tmp_path / "out")  # fmt: skip
        assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
        assert f"{huge}: image of 30000x30000 pixels (900 megapixels) is too large" in err
        assert "at most 64 megapixels" in err
        assert not (tmp_path / "out").exists()

    def test_a_format_pillow_does_not_read_is_checked_once_decoded(
        self, tmp_path: Path, monkeypatch
    ) -> None:
        hdr = _write(tmp_path / "t.hdr", np.zeros((20, 30, 3), np.float32))  # Radiance HDR
        monkeypatch.setattr("xspec.register.MAX_PIXELS", 500)
        with pytest.raises(UserError, match="t.hdr: image of 20x30 pixels"):
            read_image(hdr)

    def test_the_limit_is_in_the_help(self, capsys) -> None:
        with pytest.raises(SystemExit):
            main(["register", "--help"])
        assert f"at most {MAX_PIXELS // 10**6} megapixels" in " ".join(
            capsys.readouterr().out.split()
        )


def test_failed_run_leaves_no_earlier_overlay(visible_pair, tmp_path: Path, capsys) -> None:
    """Every output in --out is the last run's: a failed estimate removes the earlier overlay
    (it used to stay beside a homography.json saying "ok": false)."""
    out = tmp_path / "out"
    assert _run(capsys, *visible_pair, "--method", "sift", "--params", PARAMS, "--out", out)[0] == 0
    assert (out / "overlay.png").is_file()
    blank = [_write(tmp_path / f"{n}.png", np.zeros((64, 64), np.uint8)) for n in "tv"]
    code, _, err = _run(capsys, *blank, "--method", "sift", "--params", PARAMS, "--out", out)
    assert code == 2 and "failed" in err
    assert json.loads((out / "homography.json").read_text())["ok"] is False
    assert cv2.imread(str(out / "matches.png")).shape == (64, 128, 3)  # this run's figure
    assert sorted(p.name for p in out.iterdir()) == ["homography.json", "matches.png"]


@pytest.mark.parametrize("earlier_run", [True, False])
def test_full_disk_is_one_error_and_keeps_the_earlier_outputs(
    visible_pair, full_disk: Path, capsys, earlier_run: bool
) -> None:
    """A real 64 KiB tmpfs: the figures do not fit (homography.json does). It used to be an
    OSError traceback and a new homography.json ("ok": true) beside a truncated matches.png.
    Without an earlier run, the --out folder made for this one is removed."""
    out = full_disk / "out"
    earlier = {name: f"earlier {name}".encode() for name in OUTPUTS} if earlier_run else {}
    if earlier_run:
        out.mkdir()
        for name, data in earlier.items():
            (out / name).write_bytes(data)
    code, _, err = _run(capsys, *visible_pair, "--method", "sift", "--params", PARAMS,
                        "--out", out)  # fmt: skip
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"error: cannot write {out}/") and "No space left on device" in err
    if earlier_run:
        assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier
    assert [p.name for p in full_disk.iterdir()] == (["out"] if earlier_run else [])
