# A complete params file for a tiny end-to-end run (tests/test_e2e.py copies it over params.yaml
# in a temporary copy of the project and runs `dvc repro`). Every stage's section belongs here.
data:
  source: synthetic
  train_images: data/synthetic/training.hdf5
  train_labels: data/synthetic/training_labels.hdf5
  test_images: data/synthetic/test.hdf5
  test_labels: data/synthetic/test_labels.hdf5

synthesize:
  seed: 3
  height: 256
  width: 320
  flights:
    - {name: t01_morning, hour: 9.0, split: train, pairs: 4}
    - {name: t02_night, hour: 22.0, split: train, pairs: 3}
    - {name: e01_noon, hour: 13.0, split: test, pairs: 3}

split:
  seed: 1
  val_fraction: 0.2
  example_pairs: 2
