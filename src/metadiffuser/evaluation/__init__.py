"""Meta-test evaluation: batched episodes, contexts from warm-start data, reports."""
