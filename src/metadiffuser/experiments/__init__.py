"""The paper's experiments: definitions, a resumable runner and tables beside the paper's numbers."""
