"""Model runtime: the exported manifest, onnxruntime sessions and the model store.

Import the submodules directly: :mod:`service.runtime.manifest` (pydantic only, imported by
the pipeline for typing), :mod:`service.runtime.onnx_runtime` (the only onnxruntime importer)
and :mod:`service.runtime.model_store` (the registry the server builds). This package module
imports none of them, so that reading a manifest never loads onnxruntime.
"""
