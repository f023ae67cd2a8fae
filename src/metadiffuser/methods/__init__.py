"""Methods the pipeline trains and evaluates, and their registry (methods.registry)."""
