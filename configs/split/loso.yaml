# Leave one session out: train on the others, test on the unseen one (the thesis's 5.69 deg case).
kind: loso
train_fraction: 1.0
seed: 0
