"""What a run means: the model linearised at rest (`linear`), the performance and
validity metrics (`metrics`), batches of runs reduced to metrics (`batch`), the
linearised closed loop's response to an irregular sea and its exceedance statistics
(`spectral`), and the trajectory files (`files`).

Imports only from `model` and `sea` below it.
"""
