"""Checkpoints are what they claim to be: hashes of the weights, checked configs, one-line errors.

The shipped models are copied to a temporary folder and damaged there, as a bad download or a
disk error would.
"""

import json
import shutil

import pytest

from core.autoencoder import PhaseAutoencoder
from core.checkpoint import read_config, shipped, weights_sha256
from core.denoiser import PhaseDenoiser
from core.errors import CheckpointError
from core.evaluator import Evaluator
from core.generator import PhaseGenerator

LOADERS = {"autoencoder": PhaseAutoencoder, "diffusion": PhaseDenoiser, "evaluator": Evaluator}


@pytest.fixture
def copies(tmp_path):
    """Copies of the three shipped checkpoints: ``{kind: folder}``."""
    out = {}
    for kind in LOADERS:
        out[kind] = tmp_path / kind
        shutil.copytree(shipped(kind), out[kind])
    return out


def edit_config(folder, change):
    path = folder / "config.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def flip_bytes(path, offset_fraction=0.5, count=64):
    data = bytearray(path.read_bytes())
    at = int(len(data) * offset_fraction)
    data[at:at + count] = bytes(b ^ 0xFF for b in data[at:at + count])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_shipped_weights_match_the_hash_their_config_records(kind):
    assert read_config(shipped(kind), kind)["weights_sha256"] == weights_sha256(shipped(kind))


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_flipped_bytes_in_the_weights_are_refused(copies, kind):
    flip_bytes(copies[kind] / "model.safetensors")  # 64 bytes inside a tensor: still a valid file
    with pytest.raises(CheckpointError, match="not the file its config.json was saved with.*corrupt or were "
                                              "replaced") as err:
        LOADERS[kind].load(str(copies[kind]))
    assert "\n" not in str(err.value)


def test_a_corrupt_autoencoder_is_reported_as_corrupt_not_as_another_checkpoint(copies):
    flip_bytes(copies["autoencoder"] / "model.safetensors", 0.3)
    with pytest.raises(CheckpointError, match="corrupt") as err:
        PhaseGenerator.shipped(str(copies["diffusion"]), str(copies["autoencoder"]))
    assert "another autoencoder" not in str(err.value)


def test_a_diffusion_that_does_not_name_its_autoencoder_is_refused(copies):
    edit_config(copies["diffusion"], lambda m: m.pop("autoencoder_sha256"))
    with pytest.raises(CheckpointError, match="does not record which autoencoder"):
        PhaseGenerator.shipped(str(copies["diffusion"]), str(copies["autoencoder"]))


@pytest.mark.parametrize("kind, change, message", [
    ("autoencoder", lambda m: m["config"].update(max_frequency=0), "max_frequency >= 1"),
    ("autoencoder", lambda m: m["config"].update(max_frequency="30"), "max_frequency must be a whole number, got '30'"),
    ("autoencoder", lambda m: m.pop("skeleton"), "has no skeleton"),
    ("autoencoder", lambda m: m.update(feature_dim=-3), "feature_dim must be a whole number above 0"),
    ("diffusion", lambda m: m["config"].update(guidance="3"), "guidance must be a number, got '3'"),
    ("diffusion", lambda m: m["config"].update(guidance=-1.0), "guidance must be a number of 0 or more"),
    ("diffusion", lambda m: m["config"].update(schedule="sigmoid"), "schedule must be one of"),
    ("diffusion", lambda m: m["config"].update(width=128, heads=4),
     r"denoiser\.\S+ has shape \([\d, ]+\) in the file but \([\d, ]+\) in the model its config.json describes"),
    ("diffusion", lambda m: m.pop("config"), "its config.json has no 'config'"),
    ("evaluator", lambda m: m["config"].update(embed_dim=128), "has shape"),
    ("evaluator", lambda m: m["config"].update(dropout=None), "dropout must be a number, got None"),
])
def test_config_values_are_checked_with_a_one_line_message(copies, kind, change, message):
    edit_config(copies[kind], change)
    with pytest.raises(CheckpointError, match=message) as err:
        LOADERS[kind].load(str(copies[kind]))
    assert "\n" not in str(err.value)


def test_a_clean_copy_loads_and_records_its_hash(copies):
    for kind, cls in LOADERS.items():
        model = cls.load(str(copies[kind]))
        assert model.meta["weights_sha256"] == weights_sha256(copies[kind])
