"""Deployment: ONNX export of the two-stage network and its INT8 quantisation."""
