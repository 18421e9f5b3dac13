from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from xspec.params import (
    Params,
    ParamsError,
    RansacParams,
    ValidationParams,
    WeightedEvalParams,
    load_params,
    read_yaml,
    validate_params,
)

from .conftest import ROOT


@pytest.fixture
def raw() -> dict:
    return read_yaml(ROOT / "params.yaml")


def _write(tmp_path: Path, raw: dict, text: str | None = None) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(text if text is not None else yaml.safe_dump(raw))
    return path


class TestCommittedFiles:
    @pytest.mark.parametrize("name", ["params.yaml", "tests/params.tiny.yaml"])
    def test_valid(self, name: str) -> None:
        assert isinstance(load_params(ROOT / name), Params)

    def test_rotation_search_entries(self) -> None:
        methods = load_params(ROOT / "params.yaml").evaluate.methods
        for name in ("sift", "xfeat"):
            plain, searched = methods[name], methods[f"{name}_rot"]
            assert not plain.rotation_search and searched.rotation_search
            fields = ("kind", "source", "pipelines", "options")
            assert [getattr(plain, f) for f in fields] == [getattr(searched, f) for f in fields]
        # Among learned methods, the XFeat backbone's search; the MultiPoint ones do not.
        searched = {n for n, m in methods.items() if m.kind == "learned" and m.rotation_search}
        assert searched and all(n.startswith("xfeat_") for n in searched)

    def test_tiny_has_every_section_of_the_default(self) -> None:
        default = read_yaml(ROOT / "params.yaml")
        tiny = read_yaml(ROOT / "tests/params.tiny.yaml")
        assert set(tiny) == set(default)


class TestErrors:
    def _error(self, tmp_path: Path, raw: dict) -> str:
        with pytest.raises(ParamsError) as info:
            load_params(_write(tmp_path, raw))
        return str(info.value)

    def test_unknown_key(self, tmp_path: Path, raw: dict) -> None:
        raw["split"]["val_fractoin"] = 0.3
        msg = self._error(tmp_path, raw)
        assert "split.val_fractoin" in msg and "unknown key" in msg and "0.3" in msg

    def test_average_from_is_a_pretraining_key(self, tmp_path: Path, raw: dict) -> None:
        train = raw["pretrain"]["variants"]["xfeat_thermal"]["train"]
        train["epochs"] = 20  # whatever params.yaml trains, the bound is the variant's epochs
        train["average_from"] = 10
        assert isinstance(load_params(_write(tmp_path, raw)), Params)
        train["average_from"] = 20
        assert "average_from = 20 must be less than epochs = 20" in self._error(tmp_path, raw)
        del raw["pretrain"]["variants"]["xfeat_thermal"]["train"]["average_from"]
        raw["finetune"]["variants"]["xfeat_base"]["train"]["average_from"] = 0
        msg = self._error(tmp_path, raw)
        assert "variants.xfeat_base.train.average_from" in msg and "best epoch" in msg, msg

    def test_keypoint_lr_factor_is_a_variant_key(self, tmp_path: Path, raw: dict) -> None:
        raw["pretrain"]["variants"]["xfeat_thermal"]["train"]["keypoint_lr_factor"] = 10.0
        params = load_params(_write(tmp_path, raw))
        variant = params.pretrain.variants["xfeat_thermal"]
        assert variant.train.apply(params.pretrain.train).keypoint_lr_factor == 10.0
        raw["pretrain"]["variants"]["xfeat_thermal"]["train"]["keypoint_lr_factor"] = 0.0
        msg = self._error(tmp_path, raw)
        assert "xfeat_thermal.train.keypoint_lr_factor = 0.0" in msg and "greater than 0" in msg

    def test_report_method_not_evaluated(self, tmp_path: Path, raw: dict) -> None:
        raw["report"] = {"match_methods": ["sift", "surf"]}
        msg = self._error(tmp_path, raw)
        assert "report.match_methods" in msg and "['surf'] not in evaluate.methods" in msg

    def test_second_test_flight_must_be_a_test_flight(self, tmp_path: Path, raw: dict) -> None:
        raw["second_test"]["flights"][1]["split"] = "train"
        msg = self._error(tmp_path, raw)
        assert "second_test.flights[1].split = 'train'" in msg and "held out" in msg, msg
        raw["second_test"]["flights"][1]["split"] = "val"
        assert "second_test.flights[1].split = 'val'" in self._error(tmp_path, raw)

    def test_second_test_flights_have_the_synthesize_schema(
        self, tmp_path: Path, raw: dict
    ) -> None:
        raw["second_test"]["flights"][0]["hazy"] = 0.3
        assert "second_test.flights[0].hazy: unknown key" in self._error(tmp_path, raw)
        del raw["second_test"]["flights"][0]["hazy"]
        raw["second_test"]["flights"][0]["hour"] = 25.0
        assert "second_test.flights[0].hour = 25.0" in self._error(tmp_path, raw)
        raw["second_test"]["flights"][0]["hour"] = 7.0
        raw["second_test"]["flights"][0]["haze"] = float("nan")
        assert "second_test.flights[0].haze" in self._error(tmp_path, raw)
        raw["second_test"]["flights"][0]["haze"] = 0.2
        raw["second_test"]["flights"][1]["name"] = raw["second_test"]["flights"][0]["name"]
        msg = self._error(tmp_path, raw)
        assert "second_test" in msg and "names must be unique" in msg, msg

    def test_second_test_methods_must_be_evaluated(self, tmp_path: Path, raw: dict) -> None:
        raw["second_test"]["methods"] = ["sift", "surf", "xfeat"]
        msg = self._error(tmp_path, raw)
        assert "second_test.methods = ['sift', 'surf', 'xfeat']" in msg, msg
        assert "['surf'] not in evaluate.methods" in msg
        raw["second_test"]["methods"] = []
        assert "second_test.methods" in self._error(tmp_path, raw)
        raw["second_test"]["methods"] = ["sift", "sift"]
        assert "methods: names must be unique, repeated: ['sift']" in self._error(tmp_path, raw)

    def test_second_test_section(self, tmp_path: Path, raw: dict) -> None:
        raw["second_test"]["seeds"] = 2
        assert "second_test.seeds: unknown key" in self._error(tmp_path, raw)
        del raw["second_test"]["seeds"]
        raw["second_test"]["seed"] = -1
        assert "second_test.seed = -1" in self._error(tmp_path, raw)
        del raw["second_test"]["seed"]
        assert load_params(_write(tmp_path, raw)).second_test.seed == 1  # the default
        del raw["second_test"]
        assert "second_test: required key is missing" in self._error(tmp_path, raw)

    def test_second_test_rendered_at_the_synthesized_size(self, tmp_path: Path, raw: dict) -> None:
        """With real data the second test set is still rendered, at synthesize's size."""
        raw["data"] = {"source": "multipoint", "train_images": "a.h5", "train_labels": "b.h5",
                       "test_images": "c.h5", "test_labels": None}  # fmt: skip
        raw["synthesize"]["height"], raw["synthesize"]["width"] = 520, 640
        raw["evaluate"]["weighted"]["window"] = 16  # divides the real 512 x 640 images
        msg = self._error(tmp_path, raw)
        assert "evaluate.weighted.window = 16 must divide the 520 x 640 images of the second" in msg

    def test_method_option_unknown_or_mistyped(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"]["sift"]["options"] = {"nfeature": 10}
        assert "sift: bad options ['nfeature']" in self._error(tmp_path, raw)
        raw["evaluate"]["methods"]["sift"]["options"] = {}
        raw["evaluate"]["methods"]["multipoint"]["options"] = {"threshold": "abc"}
        assert "learned: bad options ['threshold']" in self._error(tmp_path, raw)

    def test_wide_ransac_threshold_must_be_wider(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["weighted"]["ransac"]["wide_threshold"] = 2.0
        msg = self._error(tmp_path, raw)
        assert "evaluate.weighted.ransac" in msg and "wide_threshold 2.0 must exceed" in msg, msg
        raw["evaluate"]["weighted"]["ransac"]["wide_threshold"] = None
        assert load_params(_write(tmp_path, raw)).evaluate.weighted.ransac.wide_threshold is None

    def test_rotation_search_is_a_bool(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"]["sift"]["rotation_search"] = "sometimes"
        assert "evaluate.methods.sift.rotation_search" in self._error(tmp_path, raw)

    def test_unknown_method_kind(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"]["sift"]["kind"] = "surf"
        msg = self._error(tmp_path, raw)
        assert "evaluate.methods.sift" in msg and "kind 'surf'" in msg and "sift" in msg

    def test_unknown_section(self, tmp_path: Path, raw: dict) -> None:
        raw["pretrian"] = {"lr": 1}
        assert "pretrian: unknown key" in self._error(tmp_path, raw)

    def test_wrong_type(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["height"] = "tall"
        msg = self._error(tmp_path, raw)
        assert "synthesize.height = 'tall'" in msg

    def test_out_of_range(self, tmp_path: Path, raw: dict) -> None:
        raw["split"]["val_fraction"] = 1.5
        msg = self._error(tmp_path, raw)
        assert "split.val_fraction = 1.5" in msg and "less than 1" in msg

    def test_negative_count_in_list(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["flights"][2]["pairs"] = -4
        assert "synthesize.flights[2].pairs = -4" in self._error(tmp_path, raw)

    def test_probability_range(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["flights"][0]["haze"] = 1.2
        assert "synthesize.flights[0].haze = 1.2" in self._error(tmp_path, raw)

    def test_homography_that_folds_over(self, tmp_path: Path, raw: dict) -> None:
        raw["augment"]["homography"]["perspective"] = 0.4  # > 0.85 * (1 - 0.2) / 2
        msg = self._error(tmp_path, raw)
        assert "augment.homography" in msg and "perspective = 0.4" in msg and "fold" in msg

    def test_reversed_range(self, tmp_path: Path, raw: dict) -> None:
        raw["augment"]["photometric"]["contrast"] = [1.8, 0.3]
        msg = self._error(tmp_path, raw)
        assert "augment.photometric" in msg and "contrast = [1.8, 0.3]" in msg

    def test_missing_required(self, tmp_path: Path, raw: dict) -> None:
        del raw["synthesize"]["flights"]
        msg = self._error(tmp_path, raw)
        assert "synthesize.flights: required key is missing" in msg

    def test_image_size_multiple_of_8(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["width"] = 642
        assert "multiples of 8" in self._error(tmp_path, raw)

    def test_synthetic_source_pins_paths(self, tmp_path: Path, raw: dict) -> None:
        raw["data"]["train_images"] = "/elsewhere/training.hdf5"
        msg = self._error(tmp_path, raw)
        assert "data" in msg and "/elsewhere/training.hdf5" in msg

    def test_duplicate_flights(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["flights"].append(copy.deepcopy(raw["synthesize"]["flights"][0]))
        assert "unique" in self._error(tmp_path, raw)

    def test_message_names_the_file(self, tmp_path: Path, raw: dict) -> None:
        raw["split"]["seed"] = -1
        path = _write(tmp_path, raw)
        with pytest.raises(ParamsError, match=str(path)):
            load_params(path)

    def test_missing_file(self, tmp_path: Path) -> None:
        with pytest.raises(ParamsError, match="not found"):
            load_params(tmp_path / "nope.yaml")

    def test_not_yaml(self, tmp_path: Path) -> None:
        with pytest.raises(ParamsError, match="not valid YAML"):
            load_params(_write(tmp_path, {}, text="data: [unclosed"))


class TestDvcStyleValues:
    """`dvc exp run -S` writes floats like `1e-05` (YAML 1.2); PyYAML alone reads a string."""

    def test_exponent_without_dot_is_a_float(self, tmp_path: Path, raw: dict) -> None:
        text = yaml.safe_dump(raw).replace("val_fraction: 0.2", "val_fraction: 2e-01")
        params = load_params(_write(tmp_path, raw, text=text))
        assert params.split.val_fraction == pytest.approx(0.2)

    def test_yaml12_floats(self, tmp_path: Path) -> None:
        path = tmp_path / "x.yaml"
        path.write_text("a: 1e-05\nb: 1.5E+3\nc: 7\nd: .inf\ne: '1e-05'\n")
        assert read_yaml(path) == {"a": 1e-05, "b": 1500.0, "c": 7, "d": float("inf"), "e": "1e-05"}

    def test_flight_hour_from_dvc_string(self, raw: dict) -> None:
        raw["synthesize"]["flights"][0]["hour"] = 1e01
        assert validate_params(raw).synthesize.flights[0].hour == 10.0


class TestRejectedBeforeAnyWork:
    """What params.yaml alone shows a stage would fail on, or would turn into NaN weights or
    failure rows with exit 0, is an error of `load_params` naming the key."""

    def _error(self, tmp_path: Path, raw: dict, text: str | None = None) -> str:
        with pytest.raises(ParamsError) as info:
            load_params(_write(tmp_path, raw, text))
        return str(info.value)

    @pytest.mark.parametrize(
        ("section", "key", "value"),
        [
            (("loss", "descriptor"), "lambda_p", "1e999"),
            (("loss", "detector_weights"), "keypoint", ".inf"),
            (("finetune", "variants", "transfer", "loss"), "transfer", ".inf"),
            (("loss",), "welsch", ".inf"),
            (("augment", "photometric"), "contrast", "[0.3, .inf]"),
        ],
    )
    def test_non_finite_numbers(
        self, tmp_path: Path, raw: dict, section: tuple, key: str, value: str
    ) -> None:
        text = yaml.safe_dump(raw)
        node = raw
        for name in section:
            node = node[name]
        node[key] = "__X__"
        text = yaml.safe_dump(raw).replace("__X__", value)
        msg = self._error(tmp_path, raw, text)
        assert ".".join((*section, key)) in msg and "finite" in msg, msg

    def test_nan_method_threshold(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"]["multipoint"]["options"] = {"threshold": "__X__"}
        msg = self._error(tmp_path, raw, yaml.safe_dump(raw).replace("__X__", ".nan"))
        assert "evaluate.methods.multipoint.options.threshold" in msg and "finite" in msg, msg

    def test_finetune_window_must_divide_the_crop(self, tmp_path: Path, raw: dict) -> None:
        raw["finetune"]["pipeline"]["window"] = 7
        assert "finetune.pipeline.window = 7 must divide augment.crop" in self._error(tmp_path, raw)

    def test_evaluation_window_must_divide_the_images(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["weighted"]["window"] = 10000
        msg = self._error(tmp_path, raw)
        assert "evaluate.weighted.window = 10000 must divide the 512 x 640 test images" in msg

    def test_crop_larger_than_the_images(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["height"], raw["synthesize"]["width"] = 128, 160
        msg = self._error(tmp_path, raw)
        assert "augment.crop = [240, 320] is larger than the 128 x 160 images" in msg

    def test_images_too_small_to_render(self, tmp_path: Path, raw: dict) -> None:
        raw["synthesize"]["height"] = 16
        msg = self._error(tmp_path, raw)
        assert "synthesize.height = 16" in msg and "32" in msg

    def test_no_method_to_evaluate(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"] = {}
        assert "evaluate.methods" in self._error(tmp_path, raw)

    def test_duplicate_keys_name_the_key_and_both_lines(self, tmp_path: Path, raw: dict) -> None:
        text = yaml.safe_dump(raw).replace("split:\n", "split:\n  seed: 5\n", 1)
        lines = text.splitlines()
        first = lines.index("split:") + 2  # the added seed: 1-based line of the key
        second = next(i for i, ln in enumerate(lines) if ln == "  seed: 0" and i >= first) + 1
        msg = self._error(tmp_path, raw, text)
        assert f"duplicate key 'seed' on lines {first} and {second}" in msg, msg


class TestStrictAndBounded:
    """Reliability III: no coercion, every seed, count and size bounded by its consumer, no
    repeated thresholds, no names that differ only in case."""

    def _error(self, tmp_path: Path, raw: dict, text: str | None = None) -> str:
        with pytest.raises(ParamsError) as info:
            load_params(_write(tmp_path, raw, text))
        return str(info.value)

    @pytest.mark.parametrize(
        ("keys", "value", "why"),
        [
            (("model", "width"), True, "valid number"),
            (("pretrain", "train", "epochs"), "2", "valid integer"),
            (("evaluate", "fast_inference"), "off", "valid boolean"),
            (("split", "val_fraction"), "0.2", "valid number"),
        ],
    )
    def test_wrong_types_are_not_coerced(self, tmp_path, raw, keys, value, why) -> None:
        section = raw
        for k in keys[:-1]:
            section = section[k]
        section[keys[-1]] = value
        msg = self._error(tmp_path, raw)
        assert f"{'.'.join(keys)} = {value!r}" in msg and why in msg, msg

    def test_off_is_a_string_not_false(self, tmp_path: Path, raw: dict) -> None:
        text = yaml.safe_dump(raw).replace("fast_inference: true", "fast_inference: 'off'")
        assert "fast_inference: 'off'" in text
        assert "valid boolean" in self._error(tmp_path, raw, text)

    def test_integers_are_floats_and_lists_are_pairs(self, tmp_path: Path, raw: dict) -> None:
        raw["model"]["width"] = 1  # an int where a float is wanted, as JSON and DVC write it
        raw["augment"]["crop"] = [240, 320]  # a YAML list for a (h, w) tuple
        params = load_params(_write(tmp_path, raw))
        assert params.model.width == 1.0 and params.augment.crop == (240, 320)

    @pytest.mark.parametrize(
        "keys",
        [
            ("evaluate", "classical", "seed"),
            ("evaluate", "seed"),
            ("split", "seed"),
            ("synthesize", "seed"),
            ("pretrain", "train", "seed"),
        ],
    )
    def test_seeds_fit_a_c_int(self, tmp_path: Path, raw: dict, keys) -> None:
        section = raw
        for k in keys[:-1]:
            section = section[k]
        section[keys[-1]] = 4294967296
        msg = self._error(tmp_path, raw)
        assert ".".join(keys) in msg and "less than or equal to 2147483647" in msg, msg

    @pytest.mark.parametrize("section", ["classical", "weighted"])
    def test_ransac_iterations_bounded(self, tmp_path: Path, raw: dict, section: str) -> None:
        ransac = raw["evaluate"][section]
        ransac = ransac["ransac"] if section == "weighted" else ransac
        ransac["max_iters"] = 3000000000
        assert "max_iters = 3000000000" in self._error(tmp_path, raw)

    def test_repeated_success_threshold(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["thresholds"]["success_px"] = [10.0, 10.0, 25.0]
        msg = self._error(tmp_path, raw)
        assert "evaluate.thresholds.success_px" in msg and "repeated 10.0" in msg, msg

    @pytest.mark.parametrize("key", ["height", "width"])
    def test_image_sides_bounded(self, tmp_path: Path, raw: dict, key: str) -> None:
        raw["synthesize"][key] = 2560000
        msg = self._error(tmp_path, raw)
        assert f"synthesize.{key} = 2560000" in msg and "8192" in msg, msg

    @pytest.mark.parametrize("section", ["finetune", "pretrain"])
    def test_variant_names_differ_in_more_than_case(self, tmp_path, raw, section) -> None:
        variants = raw[section]["variants"]
        first = next(iter(variants))
        variants[first.capitalize()] = copy.deepcopy(variants[first])
        msg = self._error(tmp_path, raw)
        assert f"{section}.variants" in msg and "differ only in case" in msg, msg

    def test_method_names_differ_in_more_than_case(self, tmp_path: Path, raw: dict) -> None:
        methods = raw["evaluate"]["methods"]
        methods["SIFT"] = copy.deepcopy(methods["sift"])
        msg = self._error(tmp_path, raw)
        assert "evaluate.methods" in msg and "'SIFT' and 'sift' differ only in case" in msg, msg

    def test_method_option_not_coerced(self, tmp_path: Path, raw: dict) -> None:
        raw["evaluate"]["methods"]["xfeat_net"]["options"]["reliability"] = "yes"
        msg = self._error(tmp_path, raw)
        assert "xfeat_net" in msg and "reliability" in msg, msg


class TestEstimator:
    """``estimator`` of both pipelines' RANSAC settings (RansacParams, WeightedRansacParams)."""

    def _error(self, tmp_path: Path, raw: dict) -> str:
        with pytest.raises(ParamsError) as info:
            load_params(_write(tmp_path, raw))
        return str(info.value)

    def test_defaults_are_the_validated_estimators(self) -> None:
        # MAGSAC++ (classical) and PROSAC (weighted at test time) by runs/estimator_validation
        # (params.yaml's comments say how); fine-tuning's validation keeps the LO-RANSAC.
        assert RansacParams().estimator == "magsac"
        assert WeightedEvalParams().ransac.estimator == "prosac"
        assert ValidationParams().ransac.estimator == "lo_ransac"
        for name in ("params.yaml", "tests/params.tiny.yaml"):
            params = load_params(ROOT / name)
            assert params.evaluate.classical.estimator == "magsac"
            assert params.evaluate.weighted.ransac.estimator == "prosac"
            assert params.finetune.validation.ransac.estimator == "lo_ransac"

    @pytest.mark.parametrize("estimator", ["opencv_ransac", "lo_ransac", "magsac", "prosac"])
    def test_every_estimator_in_both_pipelines(self, tmp_path, raw, estimator: str) -> None:
        raw["evaluate"]["classical"]["estimator"] = estimator
        raw["evaluate"]["weighted"]["ransac"]["estimator"] = estimator
        params = load_params(_write(tmp_path, raw))
        assert params.evaluate.classical.estimator == estimator
        assert params.evaluate.weighted.ransac.estimator == estimator

    @pytest.mark.parametrize("value", ["MAGSAC", "usac_magsac", "magsac++", "", 1, True, None])
    @pytest.mark.parametrize("section", ["classical", "weighted"])
    def test_invalid_value_is_one_clear_error(self, tmp_path, raw, section, value) -> None:
        ransac = raw["evaluate"][section]
        ransac = ransac["ransac"] if section == "weighted" else ransac
        ransac["estimator"] = value
        msg = self._error(tmp_path, raw)
        key = "evaluate.classical" if section == "classical" else "evaluate.weighted.ransac"
        assert f"{key}.estimator = {value!r}" in msg, msg
        assert "'opencv_ransac', 'lo_ransac', 'magsac' or 'prosac'" in msg, msg
        assert msg.count(" = ") == 1, msg  # one error, not one per accepted value


def test_bf16_modes_survive_an_unquoted_yaml_round_trip() -> None:
    """DVC rewrites params.yaml under `-S` without quotes; a YAML 1.1 reader then turns a bare
    off/on/yes/no into a boolean. Every mode must read back as itself."""
    from typing import get_args

    from xspec.params import Bf16Mode

    for mode in get_args(Bf16Mode):
        assert yaml.safe_load(f"bf16: {mode}") == {"bf16": mode}
