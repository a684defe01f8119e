# The thesis's protocol: a random 70/30 split of the rows.
kind: random
train_fraction: 0.7
seed: 0
