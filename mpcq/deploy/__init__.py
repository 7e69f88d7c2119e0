"""Layer ``deploy``: trained policies as ONNX graphs (:mod:`~mpcq.deploy.onnx`, with the onnxruntime
policy that reads them back) and the exact solver as dependency-free C (:mod:`~mpcq.deploy.codegen`,
its C templates shipped as package data). Importing it registers the ``.onnx`` policy format, so
:func:`load_policy` from here loads every format mpcq writes.
"""

from mpcq.deploy.onnx import OnnxPolicy, export_onnx
from mpcq.learn.checkpoint import load_policy
from mpcq.learn.surrogate import load_surrogate

__all__ = ["OnnxPolicy", "export_onnx", "load_policy", "load_surrogate"]
