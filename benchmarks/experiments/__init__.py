"""The paper's experiments, run by ``benchmarks/paper.py NAME``; ``common`` holds what they share."""
