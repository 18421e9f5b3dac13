# The study as a graph. Each stage names its script, the library modules it runs, the params keys
# it reads (so `dvc exp run -S key=value` reruns only what depends on that key), and its outputs.
stages:
  synthesize:
    cmd: python stages/synthesize.py --params params.yaml --out data/synthetic
    deps:
      - stages/synthesize.py
      - xspec/data/synthetic.py
      - xspec/data/generate.py
      - xspec/data/hdf5.py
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
      - xspec/data/split.py
      - xspec/data/hdf5.py
      - xspec/report/dataset_figure.py
      - xspec/params.py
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
