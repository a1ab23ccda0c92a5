"""onnxruntime sessions and BLAS thread control."""
