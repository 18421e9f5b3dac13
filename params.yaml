# Every knob of the study, one section per stage. Validated by xspec/params.py before any work
# (`xspec params check`). Where the embedded default differs from the paper, a comment gives the
# paper's value. Change a value for one experiment with `dvc exp run -S <key>=<value>`.

# Which dataset the graph reads. synthetic: the embedded default rendered by `synthesize`; the
# paths below must stay the stage's outputs. multipoint: the real MultiPoint HDF5 files (the
# paper's data: 9340 training and 4391 test pairs from 10 flights); set the four paths to them.
data:
  source: synthetic
  train_images: data/synthetic/training.hdf5
  train_labels: data/synthetic/training_labels.hdf5
  test_images: data/synthetic/test.hdf5
  test_labels: data/synthetic/test_labels.hdf5

# The embedded synthetic dataset: procedural aerial scenes, visible and thermal, MultiPoint layout.
# The paper uses the real data (7 training and 3 test flights, 512x640); this default is sized to
# render in about a minute on 2 CPU cores.
synthesize:
  seed: 0
  height: 512
  width: 640
  flights:                  # paper: 7 training and 3 test flights, 9340 / 4391 pairs
    - {name: f01_morning, hour: 8.0, split: train, pairs: 32, haze: 0.15}
    - {name: f02_noon, hour: 12.5, split: train, pairs: 32, haze: 0.08}
    - {name: f03_afternoon, hour: 15.5, split: train, pairs: 32, haze: 0.10}
    - {name: f04_dusk, hour: 19.3, split: train, pairs: 32, haze: 0.20}
    - {name: f05_night, hour: 22.5, split: train, pairs: 32, haze: 0.05}
    - {name: t01_midmorning, hour: 10.0, split: test, pairs: 24, haze: 0.12}
    - {name: t02_evening, hour: 17.5, split: test, pairs: 24, haze: 0.15}

# Training pairs into train and validation (the paper: 80 % / 20 %).
split:
  seed: 0
  val_fraction: 0.2
  example_pairs: 4
