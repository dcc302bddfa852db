"""Evaluation: the paper's metrics (Eqs. 16-17, mIoU, Hausdorff) and the evaluator over a stream."""
