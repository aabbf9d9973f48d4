"""The calibration network: datasets, training (LM + Bayesian regularisation), ONNX export and runtime."""
