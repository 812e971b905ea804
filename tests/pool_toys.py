"""A non-tuner evaluator for the generic worker pools (importable by spawned workers)."""
import os
import time


class Squares:
    def __init__(self, offset):
        self.offset = offset

    def evaluate(self, items):
        out = []
        for x in items:
            if x == "die":
                os._exit(3)
            if x == "hang":
                time.sleep(600)
            if x == "spin":
                while True:
                    pass
            out.append(x * x + self.offset)
        return out


def load(payload: bytes) -> Squares:
    return Squares(int(payload.decode()))


def fail(kind, seconds, message):
    return ("failed", kind, message)
