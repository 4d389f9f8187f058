"""Run folders: run a VO method on a sequence, store, fingerprint, resume and evaluate the run."""
