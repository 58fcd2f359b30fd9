"""Mutational fuzzing of every reader (the reliability issue): valid files, mutated (byte
flips, truncations, inserted and duplicated runs), must load or raise the product's own typed
error with a message: no crash, no hang, no other exception.

Run from the test suite (`tests/test_fuzz_readers.py`, a bounded number of cases per reader,
each reader in a subprocess with a time limit) or longer by hand:

    python tests/fuzz_readers.py READER CASES [SEED]    # READER: urdf policy demos npz checkpoint

It prints "ok N" after N cases; any unexpected exception is re-raised with the case.
"""

from __future__ import annotations

import random
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))


def mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        pos = rng.randrange(len(b) + 1) if b else 0
        if op == 0 and b:  # flip bits
            i = min(pos, len(b) - 1)
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:  # truncate
            del b[pos:]
        elif op == 2:  # insert random bytes
            b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 3 and b:  # duplicate a run
            n = rng.randint(1, min(64, len(b)))
            start = rng.randrange(len(b) - n + 1)
            b[pos:pos] = b[start : start + n]
        elif b:  # overwrite a run with a "large number" pattern
            b[pos : pos + 4] = rng.choice([b"\xff\xff\xff\x7f", b"9999", b"\x00\x00\x00\x10"])
    return bytes(b)


def seeds(tmp: Path) -> dict[str, tuple[bytes, str]]:
    """A valid input per reader: (bytes, file suffix)."""
    import numpy as np

    import ngf_rt
    from ngf_rt.demos import save_demos
    from test_training import synthetic_set

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    ds = synthetic_set(robot, n_train=2, n_test=1, steps=(4,))
    out: dict[str, tuple[bytes, str]] = {}
    out["urdf"] = (ngf_rt.default_urdf().read_bytes(), ".urdf")
    save_demos(tmp / "d.h5", ds, robot)
    out["demos"] = ((tmp / "d.h5").read_bytes(), ".h5")
    np.savez(
        tmp / "d.npz",
        q=np.stack([d.q for d in ds.demos]),
        features=np.stack([d.features for d in ds.demos]),
        object_pose=np.stack([d.object_pose for d in ds.demos]),
        joint_names=np.array(robot.joint_names),
    )
    out["npz"] = ((tmp / "d.npz").read_bytes(), ".npz")
    from ngf_rt.train.trainer import TrainConfig, Trainer

    tr = Trainer(TrainConfig(policy="ngf", hidden=(4,), epochs=1), robot, ds)
    tr.export(tmp / "p.safetensors")
    out["policy"] = ((tmp / "p.safetensors").read_bytes(), ".safetensors")
    tr.save_checkpoint(tmp / "c.pt")
    out["checkpoint"] = ((tmp / "c.pt").read_bytes(), ".pt")
    return out


def read(kind: str, path: Path) -> None:
    import ngf_rt

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    if kind == "urdf":
        ngf_rt.Robot(path)
    elif kind == "policy":
        ngf_rt.Policy.load(path, robot)
    elif kind == "demos":
        from ngf_rt.demos import load_demos

        load_demos(path, robot, check_urdf=False)
    elif kind == "npz":
        from ngf_rt.demos.importers import import_npz

        import_npz(path, task="pick", dt=1 / 60, robot=robot)
    elif kind == "checkpoint":
        from ngf_rt.train.trainer import Trainer
        from test_training import synthetic_set

        Trainer.resume(path, robot, synthetic_set(robot, n_train=2, n_test=1, steps=(4,)))


def main(kind: str, cases: int, seed: int = 0) -> None:
    import ngf_rt

    expected: tuple[type[BaseException], ...] = (ValueError,)  # UrdfError, PolicyFileError too
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        data, suffix = seeds(tmp)[kind]
        path = tmp / f"case{suffix}"
        for i in range(cases):
            case = mutate(data, rng)
            path.write_bytes(case)
            try:
                read(kind, path)
            except expected as e:
                assert str(e), f"case {i}: {type(e).__name__} without a message"
            except Exception as e:
                keep = tmp.parent / f"ngf_rt_fuzz_{kind}_{seed}_{i}{suffix}"
                keep.write_bytes(case)
                raise AssertionError(
                    f"{kind} case {i} (kept at {keep}): unexpected {type(e).__name__}: {e}"
                ) from e
    assert issubclass(ngf_rt.UrdfError, ValueError) and issubclass(
        ngf_rt.PolicyFileError, ValueError
    )
    print(f"ok {cases}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) > 3 else 0)
