# The study as a graph. Each stage names its script, the library modules it runs (its import
# closure inside xspec/, checked by tests/test_dvc_deps.py), the params keys it reads (so
# `dvc exp run -S key=value` reruns only what depends on that key), and its outputs.
stages:
  synthesize:
    cmd: python stages/synthesize.py --params params.yaml --out data/synthetic
    deps:
      - stages/synthesize.py
      - xspec/__init__.py
      - xspec/data/__init__.py
      - xspec/data/generate.py
      - xspec/data/hdf5.py
      - xspec/data/synthetic
      - xspec/errors.py
      - xspec/params.py
    params:
      - data.source
      - synthesize
    outs:
      - data/synthetic

  split:
    cmd: >-
      python stages/split.py --params params.yaml --out data/split.json
      --figure reports/figures/dataset_examples.png
    deps:
      - stages/split.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/data/__init__.py
      - xspec/data/hdf5.py
      - xspec/data/split.py
      - xspec/digest.py
      - xspec/errors.py
      - xspec/params.py
      - xspec/report/__init__.py
      - xspec/report/dataset_figure.py
      - ${data.train_images}
      - ${data.train_labels}
      - ${data.test_images}
    params:
      - data
      - split
    outs:
      - data/split.json
    plots:
      - reports/figures/dataset_examples.png:
          cache: false

  pretrain:
    foreach: ${pretrain.variants}
    do:
      cmd: >-
        python stages/pretrain.py --params params.yaml --variant ${key} --split data/split.json
        --checkpoint models/pretrain/${key}.ckpt --out models/pretrain/${key}.pt
        --live dvclive/pretrain/${key}
      deps:
        - stages/pretrain.py
        - xspec/__init__.py
        - xspec/atomic.py
        - xspec/data/__init__.py
        - xspec/data/augment.py
        - xspec/data/dataset.py
        - xspec/data/hdf5.py
        - xspec/data/homography.py
        - xspec/data/split.py
        - xspec/digest.py
        - xspec/errors.py
        - xspec/evaluation/__init__.py
        - xspec/evaluation/metrics.py
        - xspec/geometry.py
        - xspec/model/__init__.py
        - xspec/model/io.py
        - xspec/model/network.py
        - xspec/model/xfeat.py
        - xspec/params.py
        - xspec/training/__init__.py
        - xspec/training/checkpoint.py
        - xspec/training/device.py
        - xspec/training/distributed.py
        - xspec/training/early_stopping.py
        - xspec/training/interpolation.py
        - xspec/training/live.py
        - xspec/training/loop.py
        - xspec/training/optimizer.py
        - xspec/training/losses.py
        - xspec/training/pretrain.py
        - xspec/training/sampler.py
        - xspec/training/validation.py
        - data/split.json
        - ${data.train_images}
        - ${data.train_labels}
      params:
        - model
        - augment
        - pretrain.train
        - pretrain.detector_prior
        - loss
        - pretrain.variants.${key}
      outs:
        - models/pretrain/${key}.pt
        - models/pretrain/${key}.ckpt:
            persist: true
            cache: false
      metrics:
        - dvclive/pretrain/${key}/metrics.json:
            cache: false
      plots:
        - dvclive/pretrain/${key}/plots/metrics:
            cache: false
            x: step

  # XFeat's packaged network, untrained, as our checkpoint: the reference method xfeat_net.
  xfeat_packaged:
    cmd: python stages/xfeat_packaged.py --out models/xfeat_packaged.pt
    deps:
      - stages/xfeat_packaged.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/errors.py
      - xspec/model/__init__.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/xfeat.py
    outs:
      - models/xfeat_packaged.pt

  finetune:
    foreach: ${finetune.variants}
    do:
      cmd: >-
        python stages/finetune.py --params params.yaml --variant ${key}
        --init models/pretrain/${item.init}.pt --split data/split.json
        --checkpoint models/finetune/${key}.ckpt --out models/finetune/${key}.pt
        --live dvclive/finetune/${key} --metrics metrics/finetune/${key}.json
      deps:
        - stages/finetune.py
        - xspec/__init__.py
        - xspec/atomic.py
        - xspec/data/__init__.py
        - xspec/data/augment.py
        - xspec/data/dataset.py
        - xspec/data/hdf5.py
        - xspec/data/homography.py
        - xspec/data/split.py
        - xspec/digest.py
        - xspec/errors.py
        - xspec/evaluation/__init__.py
        - xspec/evaluation/metrics.py
        - xspec/geometry.py
        - xspec/model/__init__.py
        - xspec/model/io.py
        - xspec/model/network.py
        - xspec/model/xfeat.py
        - xspec/params.py
        - xspec/registration/__init__.py
        - xspec/registration/estimate.py
        - xspec/registration/extract.py
        - xspec/registration/interface.py
        - xspec/registration/match.py
        - xspec/registration/pipelines.py
        - xspec/registration/ransac.py
        - xspec/registry.py
        - xspec/training
        - data/split.json
        - models/pretrain/${item.init}.pt
        - ${data.train_images}
        - ${data.train_labels}
      params:
        - augment
        - loss
        - finetune.train
        - finetune.pipeline
        - finetune.validation
        - finetune.variants.${key}
      outs:
        - models/finetune/${key}.pt
        - models/finetune/${key}.ckpt:
            persist: true
            cache: false
      metrics:
        - metrics/finetune/${key}.json:
            cache: false
        - dvclive/finetune/${key}/metrics.json:
            cache: false
      plots:
        - dvclive/finetune/${key}/plots/metrics:
            cache: false
            x: step

  # Each method's share of evaluate (the protocol, its entry, its pipelines' settings), one
  # file per method: predict@<method> depends on its file, not on all of evaluate, so a change
  # of evaluate.weighted leaves the classical-only methods as they are (their files hash the
  # same and DVC skips them).
  predict_settings:
    cmd: python stages/predict_settings.py --params params.yaml --out results/settings
    deps:
      - stages/predict_settings.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/errors.py
      - xspec/evaluation/__init__.py
      - xspec/evaluation/metrics.py
      - xspec/evaluation/settings.py
      - xspec/geometry.py
      - xspec/methods
      - xspec/model/__init__.py
      - xspec/model/fold.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/precision.py
      - xspec/model/xfeat.py
      - xspec/params.py
      - xspec/registration
      - xspec/registry.py
    params:
      - evaluate.seed
      - evaluate.fast_inference
      - evaluate.bf16
      - evaluate.source_spectrum
      - evaluate.max_pairs
      - evaluate.homography
      - evaluate.classical
      - evaluate.weighted
      - evaluate.methods
    outs:
      - results/settings

  # Each method once over the test protocol: features, matches and estimates, exported to
  # results/predict/<method>/predictions.h5 (no metric is computed here).
  predict:
    foreach: ${evaluate.methods}
    do:
      cmd: >-
        python stages/predict.py --params params.yaml --method ${key} --split data/split.json
        --settings results/settings/${key}.json --out results/predict/${key}
      deps:
        - stages/predict.py
        - xspec/__init__.py
        - xspec/atomic.py
        - xspec/data/__init__.py
        - xspec/data/hdf5.py
        - xspec/data/homography.py
        - xspec/data/split.py
        - xspec/digest.py
        - xspec/errors.py
        - xspec/evaluation/__init__.py
        - xspec/evaluation/metrics.py
        - xspec/evaluation/predict.py
        - xspec/evaluation/protocol.py
        - xspec/evaluation/results.py
        - xspec/evaluation/runner.py
        - xspec/evaluation/settings.py
        - xspec/geometry.py
        - xspec/methods
        - xspec/model/__init__.py
        - xspec/model/fold.py
        - xspec/model/io.py
        - xspec/model/network.py
        - xspec/model/precision.py
        - xspec/model/xfeat.py
        - xspec/params.py
        - xspec/registration
        - xspec/registry.py
        - data/split.json
        - ${data.test_images}
        - ${item.source}
        - results/settings/${key}.json
      outs:
        - results/predict/${key}

  # Per-pair metrics of every method from its predictions; reads evaluate.thresholds, so a
  # threshold change reruns this stage and the report, never a network.
  score:
    cmd: >-
      python stages/score.py --params params.yaml --predictions results/predict
      --out results/score
    deps:
      - stages/score.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/data/__init__.py
      - xspec/data/hdf5.py
      - xspec/data/homography.py
      - xspec/data/split.py
      - xspec/digest.py
      - xspec/errors.py
      - xspec/evaluation
      - xspec/geometry.py
      - xspec/methods/__init__.py
      - xspec/methods/base.py
      - xspec/methods/learned.py
      - xspec/methods/lghd.py
      - xspec/methods/orb.py
      - xspec/methods/registry.py
      - xspec/methods/sift.py
      - xspec/methods/superpoint.py
      - xspec/model/__init__.py
      - xspec/model/fold.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/precision.py
      - xspec/model/xfeat.py
      - xspec/params.py
      - xspec/registration
      - xspec/registry.py
      - results/predict
    params:
      - evaluate.thresholds
      - evaluate.methods
    outs:
      - results/score

  # The second, held-out test set: rendered once with its own seed and flights (second_test),
  # then every method of second_test.methods over it with the predict stage's code and the
  # test protocol of evaluate. One stage, not foreach: its deps list the source of each method
  # of second_test.methods that is not in xspec/methods (a learned method's checkpoint,
  # models/finetune/<name>.pt); tests/test_dvc_deps.py checks that none is missing.
  second_test:
    cmd: >-
      python stages/second_test.py --params params.yaml --data data/second_test
      --predictions results/second_test/predict
    deps:
      - stages/second_test.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/data/__init__.py
      - xspec/data/generate.py
      - xspec/data/hdf5.py
      - xspec/data/homography.py
      - xspec/data/split.py
      - xspec/data/synthetic
      - xspec/digest.py
      - xspec/errors.py
      - xspec/evaluation/__init__.py
      - xspec/evaluation/metrics.py
      - xspec/evaluation/predict.py
      - xspec/evaluation/protocol.py
      - xspec/evaluation/results.py
      - xspec/evaluation/runner.py
      - xspec/geometry.py
      - xspec/methods
      - xspec/model/__init__.py
      - xspec/model/fold.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/precision.py
      - xspec/model/xfeat.py
      - xspec/params.py
      - xspec/registration
      - xspec/registry.py
      - models/xfeat_packaged.pt
      - models/finetune/xfeat_transfer.pt
      - models/pretrain/xfeat_thermal.pt
    params:
      - second_test
      - synthesize.height
      - synthesize.width
      - evaluate.seed
      - evaluate.fast_inference
      - evaluate.bf16
      - evaluate.source_spectrum
      - evaluate.max_pairs
      - evaluate.homography
      - evaluate.classical
      - evaluate.weighted
      - evaluate.methods
    outs:
      - data/second_test
      - results/second_test/predict

  # The second test set's per-pair metrics: the score stage's script on its predictions.
  second_test_score:
    cmd: >-
      python stages/score.py --params params.yaml --second-test
      --predictions results/second_test/predict --out results/second_test/score
    deps:
      - stages/score.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/data/__init__.py
      - xspec/data/hdf5.py
      - xspec/data/homography.py
      - xspec/data/split.py
      - xspec/digest.py
      - xspec/errors.py
      - xspec/evaluation
      - xspec/geometry.py
      - xspec/methods/__init__.py
      - xspec/methods/base.py
      - xspec/methods/learned.py
      - xspec/methods/lghd.py
      - xspec/methods/orb.py
      - xspec/methods/registry.py
      - xspec/methods/sift.py
      - xspec/methods/superpoint.py
      - xspec/model/__init__.py
      - xspec/model/fold.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/precision.py
      - xspec/model/xfeat.py
      - xspec/params.py
      - xspec/registration
      - xspec/registry.py
      - results/second_test/predict
    params:
      - evaluate.thresholds
      - second_test.methods
    outs:
      - results/second_test/score

  # The results database (per-pair rows and the views of reports/sql/views.sql), the paper's
  # tables (reports/sql/*.sql rendered with the paper's numbers) and figures (from the database
  # and the exported predictions; no network runs here). The reports of the default run are
  # committed (cache: false).
  report:
    cmd: >-
      python stages/report.py --params params.yaml --split data/split.json
      --results results/score --predictions results/predict
      --second-test results/second_test/score --sql reports/sql
      --paper reports/paper_numbers.yaml --db reports/results.duckdb --tables reports/tables.md
      --figures reports/figures --metrics metrics/report.json
    deps:
      - stages/report.py
      - xspec/__init__.py
      - xspec/atomic.py
      - xspec/data/__init__.py
      - xspec/data/hdf5.py
      - xspec/data/homography.py
      - xspec/data/split.py
      - xspec/digest.py
      - xspec/errors.py
      - xspec/evaluation/__init__.py
      - xspec/evaluation/metrics.py
      - xspec/evaluation/predict.py
      - xspec/evaluation/protocol.py
      - xspec/evaluation/results.py
      - xspec/geometry.py
      - xspec/methods/__init__.py
      - xspec/methods/base.py
      - xspec/methods/learned.py
      - xspec/methods/lghd.py
      - xspec/methods/orb.py
      - xspec/methods/registry.py
      - xspec/methods/sift.py
      - xspec/methods/superpoint.py
      - xspec/model/__init__.py
      - xspec/model/fold.py
      - xspec/model/io.py
      - xspec/model/network.py
      - xspec/model/precision.py
      - xspec/model/xfeat.py
      - xspec/params.py
      - xspec/registration
      - xspec/registry.py
      - xspec/report/__init__.py
      - xspec/report/exact_tests.py
      - xspec/report/figures.py
      - xspec/report/formats.py
      - xspec/report/intervals.py
      - xspec/report/overlays.py
      - xspec/report/registration_figures.py
      - xspec/report/tables.py
      - reports/sql
      - reports/paper_numbers.yaml
      - results/score
      - results/predict
      - results/second_test/score
      - data/split.json
      - ${data.test_images}
    params:
      - evaluate
      - second_test
      - report
    outs:
      - reports/results.duckdb:
          cache: false
      - reports/tables.md:
          cache: false
    metrics:
      - metrics/report.json:
          cache: false
    plots:
      - reports/figures/ace_boxplot.png:
          cache: false
      - reports/figures/success_curves.png:
          cache: false
      - reports/figures/alignment_overlays.png:
          cache: false
      - reports/figures/matches.png:
          cache: false
