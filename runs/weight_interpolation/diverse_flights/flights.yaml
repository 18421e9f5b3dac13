# synthesize.flights of the run (the training flights; the two test flights unchanged), then
# dvc repro pretrain@xfeat_thermal (the study's recipe at 8fe5bae's parent, alpha 1) and
# python scripts/weight_interpolation.py models/pretrain/xfeat_thermal.ckpt --alphas 1 0.75
    - {name: d00_h060, hour: 6.0, split: train, pairs: 8, haze: 0.05}
    - {name: d01_h069, hour: 6.9, split: train, pairs: 8, haze: 0.1}
    - {name: d02_h078, hour: 7.8, split: train, pairs: 8, haze: 0.15}
    - {name: d03_h087, hour: 8.7, split: train, pairs: 8, haze: 0.2}
    - {name: d04_h096, hour: 9.6, split: train, pairs: 8, haze: 0.25}
    - {name: d05_h105, hour: 10.5, split: train, pairs: 8, haze: 0.05}
    - {name: d06_h114, hour: 11.4, split: train, pairs: 8, haze: 0.1}
    - {name: d07_h123, hour: 12.3, split: train, pairs: 8, haze: 0.15}
    - {name: d08_h132, hour: 13.2, split: train, pairs: 8, haze: 0.2}
    - {name: d09_h141, hour: 14.1, split: train, pairs: 8, haze: 0.25}
    - {name: d10_h150, hour: 15.0, split: train, pairs: 8, haze: 0.05}
    - {name: d11_h159, hour: 15.9, split: train, pairs: 8, haze: 0.1}
    - {name: d12_h168, hour: 16.8, split: train, pairs: 8, haze: 0.15}
    - {name: d13_h177, hour: 17.7, split: train, pairs: 8, haze: 0.2}
    - {name: d14_h186, hour: 18.6, split: train, pairs: 8, haze: 0.25}
    - {name: d15_h195, hour: 19.5, split: train, pairs: 8, haze: 0.05}
    - {name: d16_h204, hour: 20.4, split: train, pairs: 8, haze: 0.1}
    - {name: d17_h213, hour: 21.3, split: train, pairs: 8, haze: 0.15}
    - {name: d18_h222, hour: 22.2, split: train, pairs: 8, haze: 0.2}
    - {name: d19_h231, hour: 23.1, split: train, pairs: 8, haze: 0.25}
