import numpy as np
import pytest
import torch
from torch import nn

from xspec.methods.learned import Learned
from xspec.model.fold import ChannelAffine, FoldedMultiPoint, fold_batchnorm
from xspec.model.io import save_weights
from xspec.model.network import MultiPoint


def _randomise_batchnorms(model: nn.Module, seed: int, negative: bool) -> None:
    """Running statistics and affine parameters far from the identity; some scales < 0."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for bn in (m for m in model.modules() if isinstance(m, nn.BatchNorm2d)):
            c = bn.num_features
            bn.running_mean.copy_(torch.rand(c, generator=gen) * 2 - 1)
            bn.running_var.copy_(torch.rand(c, generator=gen) * 1.5 + 0.5)
            low = -1.0 if negative else 0.2
            bn.weight.copy_(torch.rand(c, generator=gen) * (1.5 - low) + low)
            bn.bias.copy_(torch.rand(c, generator=gen) * 2 - 1)


class TestFoldBatchnorm:
    @pytest.mark.parametrize("negative", [False, True])
    @pytest.mark.parametrize("size", [(64, 96), (48, 40)])
    def test_same_outputs(self, negative: bool, size: tuple[int, int]) -> None:
        torch.manual_seed(0)
        model = MultiPoint(width=0.25)
        _randomise_batchnorms(model, 1, negative)
        model.eval()
        folded = fold_batchnorm(model)
        image = torch.rand(2, 1, *size)
        with torch.no_grad():
            ref, out = model(image), folded(image)
        for key in ("logits", "descriptors"):
            assert out[key].shape == ref[key].shape
            torch.testing.assert_close(out[key], ref[key], rtol=1e-4, atol=1e-5)

    def test_no_batchnorm_left_and_pools_guarded(self) -> None:
        model = MultiPoint(width=0.25)
        _randomise_batchnorms(model, 2, negative=False)
        folded = fold_batchnorm(model.eval())
        assert isinstance(folded, FoldedMultiPoint)
        assert not any(isinstance(m, nn.BatchNorm2d) for m in folded.modules())
        # All scales positive: every BN folds, no explicit affine layer remains.
        assert not any(isinstance(m, ChannelAffine) for m in folded.modules())
        _randomise_batchnorms(model, 2, negative=True)
        folded = fold_batchnorm(model.eval())
        # A negative scale cannot pass a max-pool: the three BNs before the pools stay affine.
        assert sum(isinstance(m, ChannelAffine) for m in folded.modules()) == 3

    def test_does_not_change_the_model(self) -> None:
        model = MultiPoint(width=0.25).eval()
        before = {k: v.clone() for k, v in model.state_dict().items()}
        fold_batchnorm(model)
        for k, v in model.state_dict().items():
            assert torch.equal(v, before[k])

    def test_channels_last_input(self) -> None:
        model = MultiPoint(width=0.25)
        _randomise_batchnorms(model, 3, negative=True)
        folded = fold_batchnorm(model.eval()).to(memory_format=torch.channels_last)
        image = torch.rand(1, 1, 32, 48)
        with torch.no_grad():
            ref = model(image)
            out = folded(image.contiguous(memory_format=torch.channels_last))
        torch.testing.assert_close(out["logits"], ref["logits"], rtol=1e-4, atol=1e-5)


class TestLearnedFastPath:
    def test_same_features(self, tmp_path) -> None:
        torch.manual_seed(0)
        model = MultiPoint(width=0.25)
        _randomise_batchnorms(model, 4, negative=False)
        save_weights(tmp_path / "m.pt", model)
        image = np.random.default_rng(0).random((64, 96), dtype=np.float32)
        plain = Learned(tmp_path / "m.pt", threshold=0.0, fast=False)(image)
        fast = Learned(tmp_path / "m.pt", threshold=0.0, fast=True)(image)
        # The same NMS peaks; near-equal scores may swap places in the strongest-first order.
        assert len(plain) > 0
        order_p = np.lexsort(plain.keypoints.T)
        order_f = np.lexsort(fast.keypoints.T)
        np.testing.assert_array_equal(fast.keypoints[order_f], plain.keypoints[order_p])
        np.testing.assert_allclose(fast.scores[order_f], plain.scores[order_p], rtol=1e-4)
        np.testing.assert_allclose(fast.descriptors[order_f], plain.descriptors[order_p], atol=1e-5)
        for key in ("logits", "descriptors"):
            assert fast.dense[key].is_contiguous()
            torch.testing.assert_close(fast.dense[key], plain.dense[key], rtol=1e-4, atol=1e-5)
