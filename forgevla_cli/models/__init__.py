"""Models: policies (and, later, backbones and the instruction classifier)."""
