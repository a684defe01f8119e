# Both of the thesis's protocols in one run: the random 70/30 fold and one leave-one-session-out
# fold per session (plus the deploy fold every run has). `make all` trains this.
kind: both
train_fraction: 0.7
seed: 0
