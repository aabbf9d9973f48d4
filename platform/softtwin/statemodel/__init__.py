"""The learned state model of the flex finger: pressure and strain history -> curvature.

`dataset` reads session recordings into paired series and splits them by time; `train`
(PyTorch, the optional `train` extra) fits an LSTM and a feed-forward baseline on the same split;
`export` writes the single-step ONNX model and its card; `stage` runs it live with ONNX Runtime
only (no torch); `report` writes the comparison; `cli` is `softtwin train-lstm`.
"""
