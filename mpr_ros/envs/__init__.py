"""Environments of the study: batched numpy dynamics, PettingZoo faces and scripted opponents."""
