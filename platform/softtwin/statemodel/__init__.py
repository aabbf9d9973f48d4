"""The learned state model of the flex finger: pressure and strain history -> curvature.

`dataset` reads session recordings into paired series and `split` cuts them by time; `train`
(PyTorch, the optional `train` extra) fits an LSTM and a feed-forward baseline on the same split;
`export` writes the single-step ONNX models; `fit` runs it all and writes the card, with `metrics`
and `report`; `runtime` and `stage` run the model live with ONNX Runtime only (no torch); `cli`
is `softtwin train-lstm`.
"""
