"""The job loop: claim, run the pipeline, store, retry, dead-letter, graceful stop."""
