"""Training loops (``python -m core train <model> --config NAME``)."""
