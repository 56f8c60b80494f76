"""Training a pose posterior: batches, the loop, the critic stage, exact resume, DDP."""
