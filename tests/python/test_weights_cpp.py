"""The C++ weight-file reader agrees with the torch exporter and refuses what the torch reader refuses."""
from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

import pb4u_cpp
from pb4u.model import ModelConfig, Pb4uModel
from pb4u.weights import save_weights, seal


@pytest.mark.parametrize("config", [ModelConfig(latent=8, hidden_layers=1, mgn_layers=2),
                                    ModelConfig(latent=8, hidden_layers=2, mgn_layers=1, propagation="edge_mlp"),
                                    ModelConfig(latent=8, hidden_layers=1, mgn_layers=1, propagation="none",
                                                scaling="off")])
def test_cpp_reads_what_torch_wrote(tmp_path, config):
    torch.manual_seed(0)
    model = Pb4uModel(config)
    save_weights(model, tmp_path / "w.h5", {"note": "test"})
    w = pb4u_cpp.load_weights(tmp_path / "w.h5")
    assert w.format_version == 2 and w.config.parametrisation == 2
    assert w.source == tmp_path / "w.h5"   # the CLI names outputs' weights from it
    assert w.config.latent == 8 and w.config.propagation == config.propagation
    assert sorted(w.tensor_names) == sorted(name for name, _ in model.named_parameters())
    for name, p in model.named_parameters():
        np.testing.assert_array_equal(w.tensor(name), p.detach().numpy())
    mean, std = w.normalizer("node")
    np.testing.assert_array_equal(mean, model.node_normalizer.mean.numpy())
    assert '"note": "test"' in w.training


def test_cpp_refuses_bad_weight_files(tmp_path):
    path = tmp_path / "w.h5"
    save_weights(Pb4uModel(ModelConfig(latent=8, mgn_layers=1)), path)
    with h5py.File(path, "a") as h5:
        h5.attrs["format_version"] = 3
    seal(path)  # an edited file needs a new seal
    with pytest.raises(pb4u_cpp.Error, match="version 3; this pb4u reads versions up to 2"):
        pb4u_cpp.load_weights(path)
    save_weights(Pb4uModel(ModelConfig(latent=8, mgn_layers=1)), path)
    with h5py.File(path, "a") as h5:
        del h5["tensors/layers.0.node.0.bias"]
    seal(path)  # an edited file needs a new seal
    with pytest.raises(pb4u_cpp.Error, match=r"lacks the tensor 'layers.0.node.0.bias' of shape \(8,\)"):
        pb4u_cpp.load_weights(path)
    save_weights(Pb4uModel(ModelConfig(latent=8, mgn_layers=1)), path)
    with h5py.File(path, "a") as h5:
        h5.attrs["config.mgn_layers"] = 2  # the file now promises a second layer it does not hold
    seal(path)  # an edited file needs a new seal
    with pytest.raises(pb4u_cpp.Error, match="lacks the tensor 'layers.1"):
        pb4u_cpp.load_weights(path)
    data = path.read_bytes()
    (tmp_path / "cut.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(pb4u_cpp.Error):
        pb4u_cpp.load_weights(tmp_path / "cut.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(pb4u_cpp.Error, match="not an HDF5 weight file"):
        pb4u_cpp.load_weights(tmp_path / "text.h5")
    with h5py.File(tmp_path / "other.h5", "w") as h5:
        h5["x"] = np.zeros(3)
    seal(tmp_path / "other.h5")
    with pytest.raises(pb4u_cpp.Error, match="not a pb4u weight file"):
        pb4u_cpp.load_weights(tmp_path / "other.h5")
    with pytest.raises(pb4u_cpp.Error, match="does not exist"):
        pb4u_cpp.load_weights(tmp_path / "missing.h5")


def test_engine_free_fall_of_an_untrained_parametrisation_2_model_is_exact(tmp_path):
    """The engine's untrained model (decoder at zero) adds exactly g dt² per frame, at any speed:
    30 frames of the rest shape falling from rest drop every vertex by Σ n g dt² = 5.0685 m."""
    from pb4u.assets.garments import make_garment
    v, f, _ = make_garment("tshirt", 600)
    save_weights(Pb4uModel(ModelConfig(latent=8, mgn_layers=1)), tmp_path / "untrained.h5")
    rest = np.ascontiguousarray(v, np.float32)
    sim = pb4u_cpp.Simulator(str(tmp_path / "untrained.h5"), rest, np.asarray(f, np.int32), max_stretch=0,
                             max_speed=0, drift_frames=0)
    run = sim.rollout(rest, 30)
    drop = rest[:, 1] - run["positions"][-1][:, 1]
    exact = 9.81 * (1 / 30) ** 2 * sum(range(1, 31))
    assert exact == pytest.approx(5.0685, abs=1e-4)
    np.testing.assert_allclose(drop, exact, rtol=0, atol=2e-5)   # float32 positions near 5 m
    np.testing.assert_allclose(run["positions"][-1][:, [0, 2]], rest[:, [0, 2]], rtol=0, atol=0)


def test_a_weight_file_whose_version_and_parametrisation_disagree_is_refused(tmp_path):
    path = tmp_path / "w.h5"
    save_weights(Pb4uModel(ModelConfig(latent=8, mgn_layers=1)), path)
    with h5py.File(path, "a") as h5:
        assert int(h5.attrs["format_version"]) == 2 and int(h5.attrs["config.parametrisation"]) == 2
        h5.attrs["format_version"] = 1
    seal(path)
    with pytest.raises(pb4u_cpp.Error, match="inconsistent"):
        pb4u_cpp.load_weights(str(path))
    from pb4u.weights import WeightFileError, load_weights
    with pytest.raises(WeightFileError, match="inconsistent"):
        load_weights(path)


def test_export_sets_the_default_refinement_and_keeps_the_trained_one(tmp_path):
    """python -m pb4u.export --refine N: the weights' default sweeps are N, the training record keeps
    the sweeps the checkpoint was trained with."""
    import json
    from pb4u import export
    model = Pb4uModel(ModelConfig(latent=8, hidden_layers=1, mgn_layers=1, refine=5))
    torch.save({"model": model.state_dict(), "model_config": model.config.to_json(), "step": 3,
                "log": [{"step": 3}]}, tmp_path / "c.pt")
    assert export.main(["--checkpoint", str(tmp_path / "c.pt"), "--refine", "20", "--out", str(tmp_path / "w.h5")]) == 0
    w = pb4u_cpp.load_weights(tmp_path / "w.h5")
    assert w.config.refine == 20
    assert json.loads(w.training)["trained_refine"] == 5
    assert export.main(["--checkpoint", str(tmp_path / "c.pt"), "--out", str(tmp_path / "v.h5")]) == 0
    assert pb4u_cpp.load_weights(tmp_path / "v.h5").config.refine == 5
    with pytest.raises(SystemExit):
        export.main(["--checkpoint", str(tmp_path / "c.pt"), "--refine", "-1", "--out", str(tmp_path / "x.h5")])
    # --scaling: the file's update scaling, the trained one kept in the record
    assert export.main(["--checkpoint", str(tmp_path / "c.pt"), "--scaling", "observed", "--out", str(tmp_path / "o.h5")]) == 0
    o = pb4u_cpp.load_weights(tmp_path / "o.h5")
    assert o.config.scaling == "observed" and json.loads(o.training)["trained_scaling"] == "vertex"
    assert pb4u_cpp.load_weights(tmp_path / "v.h5").config.scaling == "vertex"
    with pytest.raises(SystemExit):
        export.main(["--checkpoint", str(tmp_path / "c.pt"), "--scaling", "sideways", "--out", str(tmp_path / "x.h5")])
