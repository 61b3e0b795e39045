"""The ONNX tooling of export time (torch and the onnx package; inference never imports it).

- :mod:`.export`: a model folder's networks as ONNX graphs whose weights stay in its ``*.safetensors`` files
- :mod:`.graphs`: the torch modules traced into those graphs (onnxruntime's fused attention and GELU)
- :mod:`.int8`: the int8 versions of the sampling graphs (onnxruntime's dynamic quantization)

The graphs run on :mod:`mcm_ldm_core.runtime.onnx_backend` (numpy and onnxruntime only).
"""
