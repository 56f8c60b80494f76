"""Drawing pose samples from a trained posterior."""
