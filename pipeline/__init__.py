"""fibercal calibration pipeline: data preparation, model fitting and evaluation stages."""
