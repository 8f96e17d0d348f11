"""Training-side model code: torch only, never imported by the serving path.

The serving path (``service/pipeline``, ``service/runtime``, ``service/protocol``,
``service/sim``) runs the ONNX graphs written by :mod:`service.training.export` with
onnxruntime and numpy; the runtime image has no torch (engineering guide, guideline 8).
Modules: ``config`` (model configs), ``representation`` (grasp <-> flow vector, torch),
``flows`` (conditional Glow), ``networks`` (BPS extractor, posterior, cVAE, evaluator),
``models`` (FFHFlow-lvm, FFHFlow-cnf, cVAE, evaluator: losses and sampling), ``export``
(ONNX + manifest), ``export_cli`` (``ffhflow export``).
"""
