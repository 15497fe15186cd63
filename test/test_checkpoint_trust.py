"""Where a node loads announced checkpoints from (checkpoint.trusted_path), the refusal of what is not a
regular file, and what a restarted trainer goes on from (latest_version, remove_temporaries)."""
import os
from pathlib import Path

import pytest

from mpr_ros.checkpoint import (CheckpointError, UntrustedCheckpoint, latest_version, load_checkpoint,
                                next_version, remove_temporaries, trusted_path, versioned_path)
from mpr_ros.policy import SHIPPED_CHECKPOINT


@pytest.fixture
def dirs(tmp_path):
    allowed, outside = tmp_path / "allowed", tmp_path / "outside"
    allowed.mkdir()
    outside.mkdir()
    (allowed / "phi_1.safetensors").write_bytes(b"x")
    (outside / "phi_1.safetensors").write_bytes(b"x")
    (allowed / "sub").mkdir()
    (allowed / "sub" / "phi.safetensors").write_bytes(b"x")
    return allowed, outside


def test_a_file_under_the_allowed_directory_is_trusted_at_its_real_path(dirs):
    allowed, _ = dirs
    assert trusted_path(str(allowed / "phi_1.safetensors"), [allowed]) == allowed / "phi_1.safetensors"
    inner = allowed / "sub" / "phi.safetensors"
    assert trusted_path(str(inner), [allowed]) == inner
    (allowed / "link.safetensors").symlink_to(allowed / "sub" / "phi.safetensors")
    assert trusted_path(str(allowed / "link.safetensors"), [allowed]) == allowed / "sub" / "phi.safetensors"
    # the allowed directory itself reached through a link: its real path is compared
    (allowed.parent / "alias").symlink_to(allowed)
    assert trusted_path(str(allowed.parent / "alias" / "phi_1.safetensors"), [allowed.parent / "alias"]) \
        == allowed / "phi_1.safetensors"


@pytest.mark.parametrize("case", ["outside", "symlink_out", "dotdot", "dotdot_inside", "relative", "dev_zero",
                                  "etc_passwd", "prefix_sibling", "no_dirs"])
def test_escapes_are_refused_naming_the_path_and_the_allowed_directory(dirs, case, reliability):
    allowed, outside = dirs
    roots = [allowed]
    if case == "outside":
        path, why = str(outside / "phi_1.safetensors"), "is outside the checkpoint_dir"
    elif case == "symlink_out":
        (allowed / "evil.safetensors").symlink_to(outside / "phi_1.safetensors")
        path, why = str(allowed / "evil.safetensors"), f"(real path {outside / 'phi_1.safetensors'})"
    elif case == "dotdot":
        path, why = f"{allowed}/../outside/phi_1.safetensors", "contains '..'"
    elif case == "dotdot_inside":  # would resolve inside, still refused: a trainer never announces one
        path, why = f"{allowed}/sub/../phi_1.safetensors", "contains '..'"
    elif case == "relative":
        path, why = "phi_1.safetensors", "is relative"
    elif case == "dev_zero":
        path, why = "/dev/zero", "is outside the checkpoint_dir"
    elif case == "etc_passwd":
        path, why = "/etc/passwd", "is outside the checkpoint_dir"
    elif case == "prefix_sibling":  # /x/allowed2 is not under /x/allowed
        (allowed.parent / "allowed2").mkdir()
        path, why = str(allowed.parent / "allowed2" / "phi.safetensors"), "is outside the checkpoint_dir"
    else:
        path, why, roots = str(allowed / "phi_1.safetensors"), "checkpoint_dir (none)", []
    with pytest.raises(UntrustedCheckpoint) as err:
        trusted_path(path, roots)
    assert why in str(err.value) and path in str(err.value)
    assert isinstance(err.value, CheckpointError)
    if roots:
        assert str(allowed) in str(err.value)
    reliability("a checkpoint path outside checkpoint_dir", 1, 1,
                "outside, a symlink out, '..', relative, /dev/zero, /etc/passwd, a sibling with the same "
                "prefix, no checkpoint_dir: refused naming the path and the allowed directory")


def test_a_device_or_directory_is_not_a_regular_file_and_a_missing_one_does_not_exist(tmp_path, reliability):
    for path in ("/dev/zero", "/dev/urandom", str(tmp_path)):
        with pytest.raises(CheckpointError, match="is not a regular file"):
            load_checkpoint(Path(path))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(CheckpointError, match="is not a regular file"):
        load_checkpoint(fifo)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.safetensors")
    reliability("a checkpoint that is not a regular file", 5, 5,
                "/dev/zero, /dev/urandom, a directory, a FIFO, a missing file: refused with what it is, "
                "nothing read")


def test_a_restarted_trainer_goes_on_from_the_newest_version_and_clears_unfinished_writes(tmp_path):
    output = tmp_path / "phi.safetensors"
    assert latest_version(output) is None and next_version(output) == 1
    for n in (1, 2, 10):
        versioned_path(output, n).write_bytes(b"x")
    (tmp_path / "phi_x.safetensors").write_bytes(b"x")  # not a version
    stale = [tmp_path / ".phi_11.safetensors.abc123.tmp", tmp_path / ".phi_12.safetensors.def456.tmp"]
    for p in stale:
        p.write_bytes(b"partial")
    keep = tmp_path / ".other_1.safetensors.abc.tmp"  # another output's
    keep.write_bytes(b"partial")
    assert latest_version(output) == versioned_path(output, 10) and next_version(output) == 11
    assert sorted(remove_temporaries(output)) == sorted(stale)
    assert not any(p.exists() for p in stale) and keep.exists()
    assert trusted_path(str(SHIPPED_CHECKPOINT), [SHIPPED_CHECKPOINT.parent]) == SHIPPED_CHECKPOINT
