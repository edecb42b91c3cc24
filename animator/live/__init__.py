"""Running the per-frame chain over a stream: frame sources, the threaded stage runner and the worker process."""
