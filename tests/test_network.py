from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from xspec.model import (
    CheckpointError,
    MultiPoint,
    cell_centers,
    cells_to_image,
    image_to_cells,
    load_model,
    logits_to_cells,
    logits_to_heatmap,
    sample_descriptors,
    sample_map,
    save_weights,
)
from xspec.model.network import DUSTBIN, init_detector_prior

SMALL = 0.25


def small_model(seed: int = 0) -> MultiPoint:
    torch.manual_seed(seed)
    return MultiPoint(width=SMALL)


class TestMultiPoint:
    def test_shapes_width1_240x320(self) -> None:
        model = MultiPoint().eval()
        with torch.no_grad():
            out = model(torch.rand(1, 1, 240, 320))
        assert out["logits"].shape == (1, 65, 30, 40)
        assert out["descriptors"].shape == (1, 64, 30, 40)
        torch.testing.assert_close(out["descriptors"].norm(dim=1), torch.ones(1, 30, 40))

    def test_shapes_512x640(self) -> None:
        model = MultiPoint(width=SMALL, descriptor_dim=32).eval()
        with torch.no_grad():
            out = model(torch.rand(2, 1, 512, 640))
        assert out["logits"].shape == (2, 65, 64, 80)
        assert out["descriptors"].shape == (2, 32, 64, 80)
        torch.testing.assert_close(out["descriptors"].norm(dim=1), torch.ones(2, 64, 80))

    @pytest.mark.parametrize("shape", [(1, 1, 30, 40), (1, 1, 32, 44), (1, 3, 32, 32), (32, 32)])
    def test_bad_shape_raises_naming_it(self, shape: tuple[int, ...]) -> None:
        with pytest.raises(ValueError, match=re.escape(str(shape))):
            small_model()(torch.zeros(shape))

    def test_parameter_count_width1(self) -> None:
        def block(cin: int, cout: int) -> int:  # 3x3 conv + bias, BatchNorm weight + bias
            return 9 * cin * cout + cout + 2 * cout

        def head(cout: int) -> int:  # 3x3 block 128->256, 1x1 conv 256->cout, BatchNorm(cout)
            return block(128, 256) + 256 * cout + cout + 2 * cout

        encoder = [
            (1, 64),
            (64, 64),
            (64, 64),
            (64, 64),
            (64, 128),
            (128, 128),
            (128, 128),
            (128, 128),
        ]
        expected = sum(block(cin, cout) for cin, cout in encoder) + head(65) + head(64)
        assert sum(p.numel() for p in MultiPoint().parameters()) == expected

    def test_width_scales_hidden_channels_only(self) -> None:
        model = MultiPoint(width=SMALL, descriptor_dim=16)
        convs = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
        assert [c.out_channels for c in convs] == [16, 16, 16, 16, 32, 32, 32, 32, 64, 65, 64, 16]
        assert MultiPoint(width=0.01).encoder[0][1].out_channels == 8

    def test_config_rebuilds(self) -> None:
        model = MultiPoint(width=0.5, descriptor_dim=32)
        assert model.config == {"width": 0.5, "descriptor_dim": 32}
        rebuilt = MultiPoint(**model.config)
        assert rebuilt.state_dict().keys() == model.state_dict().keys()


class TestLogitsToHeatmap:
    def test_sums_with_dustbin_to_one(self) -> None:
        logits = torch.randn(2, 65, 3, 4)
        heatmap = logits_to_heatmap(logits)
        assert heatmap.shape == (2, 24, 32)
        per_cell = image_to_cells(heatmap).sum(dim=1)  # (2, 3, 4)
        dustbin = logits.softmax(dim=1)[:, 64]
        torch.testing.assert_close(per_cell + dustbin, torch.ones(2, 3, 4))

    @pytest.mark.parametrize(("r", "c", "k"), [(0, 0, 0), (1, 2, 9), (2, 3, 63), (0, 1, 7)])
    def test_one_hot_known_pixel(self, r: int, c: int, k: int) -> None:
        logits = torch.zeros(1, 65, 3, 4)
        logits[0, k, r, c] = 10.0
        heatmap = logits_to_heatmap(logits)[0]
        y, x = divmod(int(heatmap.argmax()), heatmap.shape[1])
        assert (y, x) == (8 * r + k // 8, 8 * c + k % 8)

    def test_cells_roundtrip(self) -> None:
        image = torch.rand(2, 16, 24)
        torch.testing.assert_close(cells_to_image(image_to_cells(image)), image)
        assert logits_to_cells(torch.randn(2, 65, 2, 3)).shape == (2, 64, 2, 3)


class TestCellCenters:
    def test_known_answer(self) -> None:
        centers = cell_centers(2, 3)
        assert centers.shape == (6, 2)
        torch.testing.assert_close(centers[0], torch.tensor([3.5, 3.5]))
        torch.testing.assert_close(centers[1], torch.tensor([11.5, 3.5]))  # row-major: x first
        torch.testing.assert_close(centers[4], torch.tensor([11.5, 11.5]))


class TestSampleMap:
    def test_integer_pixels_are_centres(self) -> None:
        image = torch.rand(1, 1, 16, 24)
        points = torch.tensor([[[0.0, 0.0], [5.0, 7.0], [23.0, 15.0]]])
        sampled = sample_map(image, points, (16, 24))
        assert sampled.shape == (1, 3, 1)
        expected = image[0, 0, [0, 7, 15], [0, 5, 23]]
        torch.testing.assert_close(sampled[0, :, 0], expected)

    def test_gradcheck(self) -> None:
        values = torch.rand(1, 2, 3, 4, dtype=torch.float64, requires_grad=True)
        points = torch.tensor(
            [[[5.1, 6.2], [13.7, 9.9], [20.3, 15.1]]], dtype=torch.float64, requires_grad=True
        )
        assert torch.autograd.gradcheck(lambda v, p: sample_map(v, p, (24, 32)), (values, points))


class TestSampleDescriptors:
    def test_cell_centres_return_cells(self) -> None:
        descriptors = F.normalize(torch.randn(2, 8, 3, 4), dim=1)
        points = cell_centers(3, 4).expand(2, -1, -1)
        sampled = sample_descriptors(descriptors, points, (24, 32))
        assert sampled.shape == (2, 12, 8)
        torch.testing.assert_close(sampled, descriptors.flatten(2).transpose(1, 2))

    def test_midpoint_is_normalised_mean(self) -> None:
        descriptors = F.normalize(torch.randn(1, 8, 3, 4), dim=1)
        # halfway between cells (0, 0)-(0, 1) and (1, 1)-(2, 1)
        points = torch.tensor([[[7.5, 3.5], [11.5, 15.5]]])
        sampled = sample_descriptors(descriptors, points, (24, 32))[0]
        expected = torch.stack(
            [
                descriptors[0, :, 0, 0] + descriptors[0, :, 0, 1],
                descriptors[0, :, 1, 1] + descriptors[0, :, 2, 1],
            ]
        )
        torch.testing.assert_close(sampled, F.normalize(expected, dim=-1))

    def test_unit_norm(self) -> None:
        descriptors = torch.randn(2, 16, 3, 4)
        points = torch.rand(2, 50, 2) * torch.tensor([32.0, 24.0])
        norms = sample_descriptors(descriptors, points, (24, 32)).norm(dim=-1)
        torch.testing.assert_close(norms, torch.ones(2, 50))


class TestCheckpoints:
    def test_roundtrip_identical_outputs(self, tmp_path: Path) -> None:
        model = small_model()
        model.train()
        with torch.no_grad():
            model(torch.rand(2, 1, 32, 32))  # move the BatchNorm running statistics
        model.eval()
        path = tmp_path / "sub" / "model.pt"
        save_weights(path, model)
        loaded = load_model(path)
        assert not loaded.training
        image = torch.rand(1, 1, 32, 48)
        with torch.no_grad():
            a, b = model(image), loaded(image)
        for key in a:
            assert torch.equal(a[key], b[key])
        assert [p.name for p in tmp_path.rglob("*")] == ["sub", "model.pt"]  # no temp left over

    def test_training_checkpoint(self, tmp_path: Path) -> None:
        model = small_model().eval()
        optimizer = torch.optim.Adam(model.parameters())
        path = tmp_path / "train.pt"
        torch.save(
            {
                "config": model.config,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "step": 3,
            },
            path,
        )
        loaded = load_model(path)
        image = torch.rand(1, 1, 16, 16)
        with torch.no_grad():
            assert torch.equal(model(image)["logits"], loaded(image)["logits"])

    def test_garbage_file_raises_naming_it(self, tmp_path: Path) -> None:
        path = tmp_path / "garbage.pt"
        path.write_bytes(b"this is not a checkpoint")
        with pytest.raises(ValueError, match="garbage.pt"):
            load_model(path)

    def test_not_a_checkpoint_dict_raises(self, tmp_path: Path) -> None:
        path = tmp_path / "other.pt"
        torch.save({"weights": torch.zeros(3)}, path)
        with pytest.raises(CheckpointError, match="other.pt"):
            load_model(path)

    def test_wrong_architecture_raises(self, tmp_path: Path) -> None:
        path = tmp_path / "wide.pt"
        save_weights(path, small_model())
        checkpoint = torch.load(path)
        checkpoint["config"]["width"] = 0.5
        torch.save(checkpoint, path)
        with pytest.raises(CheckpointError, match="wide.pt"):
            load_model(path)

    def test_missing_file_raises_naming_it(self, tmp_path: Path) -> None:
        with pytest.raises(ValueError, match="missing.pt"):
            load_model(tmp_path / "missing.pt")


class TestDetectorPrior:
    def test_logit_means_are_the_log_prior(self) -> None:
        torch.manual_seed(0)
        model = MultiPoint(width=0.25)
        init_detector_prior(model, 0.03)
        logits = model.train()(torch.rand(2, 1, 64, 96))["logits"]
        # In training mode the last BatchNorm's output has exactly its bias as channel mean.
        means = logits.mean(dim=(0, 2, 3))
        expected = torch.tensor(math.log(0.97))
        torch.testing.assert_close(means[DUSTBIN], expected, atol=1e-5, rtol=0)
        torch.testing.assert_close(
            means[:DUSTBIN], torch.full((64,), math.log(0.03 / 64)), atol=1e-5, rtol=0
        )

    def test_out_of_range(self) -> None:
        for share in (0.0, 1.0, -0.1):
            with pytest.raises(ValueError, match="keypoint_share"):
                init_detector_prior(MultiPoint(width=0.25), share)
