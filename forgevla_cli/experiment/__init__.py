"""``forgevla experiment``: the paper's protocol on a simulated suite, every method, one resumable run."""
