"""``regbench train``: the loss falls, a checkpoint per epoch, best.pt, exact resume, clear errors, shipped weights."""

from __future__ import annotations

import os

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")

from regbench import config as config_mod  # noqa: E402
from regbench.cli import main  # noqa: E402
from regbench.errors import RegbenchError  # noqa: E402
from regbench.methods.posdiffnet.method import SHIPPED_WEIGHTS, UNTRAINED, WEIGHTS_DIR  # noqa: E402
from regbench.registry import methods  # noqa: E402
from regbench.train import TrainOptions, train  # noqa: E402
from regbench.train.trainer import TrainProgress  # noqa: E402

# A test-sized network (every module present) and a test-sized simulator: 3 training pairs, 1 validation pair.
TINY = {"init_dim": "8", "fine_dim": "16", "patch_dim": "16", "window_width": "8", "edge_hidden": "16",
        "transformer_hidden": "16", "ffn_hidden": "32", "max_points": "600", "knn_k": "6", "patch_topk": "48",
        "patch_points": "12"}
SIM = {"sequences": "1", "frames": "4", "beams": "16", "azimuth_step_deg": "0.6"}
VAL_SIM = {**SIM, "frames": "2"}


def options(out, epochs: int = 3, **kw) -> TrainOptions:
    base = dict(method="posdiffnet", split="sim-train", epochs=epochs, out=out, method_overrides=dict(TINY),
                split_overrides=dict(SIM), limit=2, val_split="sim-train", val_limit=1, lr=3e-3, threads=1,
                augment=("gaussian:sigma=0.05",))
    base.update(kw)
    return TrainOptions(**base)


class StopAfter(TrainProgress):
    """Interrupts the run (as Ctrl-C would) once epoch ``n`` is checkpointed."""

    def __init__(self, n: int):
        self.n = n

    def epoch_end(self, record) -> None:
        if record["epoch"] == self.n:
            raise KeyboardInterrupt


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("REGBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        yield


@pytest.fixture(scope="module")
def full_run(cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "full"
    return train(options(out))


def state(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_the_loss_falls_and_every_epoch_is_checkpointed(full_run) -> None:
    out, history = full_run.out, full_run.history
    assert [r["epoch"] for r in history] == [1, 2, 3]
    assert history[-1]["train_loss"] < history[0]["train_loss"], [r["train_loss"] for r in history]
    for epoch in (1, 2, 3):
        data = state(out / f"epoch-{epoch:03d}.pt")  # the safe unpickler reads every file the trainer writes
        assert data["trainer"]["epoch"] == epoch and data["trainer"]["optimizer"]["state"]
        assert data["format"] == "regbench-posdiffnet/1" and "state_dict" in data
    for name in ("history.json", "metrics.csv", "loss.png", "run.json"):
        assert (out / name).stat().st_size > 0
    assert "val_recall" in history[0] and 0 <= history[0]["val_recall"] <= 1


def test_best_is_kept_and_loads_as_a_checkpoint(full_run) -> None:
    best = state(full_run.out / "best.pt")
    assert best["trainer"]["best"]["epoch"] == full_run.best_epoch
    weights = state(full_run.out / "weights.pt")
    assert "trainer" not in weights and weights["extra"]["epoch"] == full_run.best_epoch
    cls = methods.get("posdiffnet")
    method = cls(config_mod.build(cls.Config, {**TINY, "checkpoint": str(full_run.out / "weights.pt")}))
    assert method.model is not None and method._weights.startswith("checkpoint ")
    epoch = state(full_run.out / f"epoch-{full_run.best_epoch:03d}.pt")["state_dict"]
    assert all(torch.equal(v, epoch[k]) for k, v in weights["state_dict"].items())


def test_resume_after_an_interruption_gives_the_same_weights(full_run, tmp_path) -> None:
    out = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        train(options(out), StopAfter(1))
    assert sorted(p.name for p in out.glob("epoch-*.pt")) == ["epoch-001.pt"]
    with pytest.raises(RegbenchError, match="--resume"):
        train(options(out))
    with pytest.raises(RegbenchError, match="seed"):
        train(options(out, seed=7, resume=True))
    resumed = train(options(out, resume=True))
    assert [r["epoch"] for r in resumed.history] == [1, 2, 3]
    a, b = state(out / "epoch-003.pt"), state(full_run.out / "epoch-003.pt")
    assert all(torch.equal(v, b["state_dict"][k]) for k, v in a["state_dict"].items())
    assert [r["train_loss"] for r in resumed.history] == [r["train_loss"] for r in full_run.history]
    assert len(a["trainer"]["sessions"]) == 2


class Notes(StopAfter):
    def __init__(self):
        super().__init__(0)
        self.notes = []

    def note(self, message: str) -> None:
        self.notes.append(message)


def test_resume_compares_the_data_not_the_splits_description(cache, tmp_path, monkeypatch) -> None:
    """A newer regbench that describes the same split with one more field still resumes (with a note); a change that
    alters the loaded arrays (here, the same pair ids with noisier clouds) is refused."""
    from regbench.split import Split

    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(options(out, epochs=2), StopAfter(1))
    resolved = Split.resolved
    monkeypatch.setattr(Split, "resolved", lambda self: {**resolved(self), "new_protocol_field": "its default"})
    notes = Notes()
    resumed = train(options(out, epochs=2, resume=True), notes)
    assert [r["epoch"] for r in resumed.history] == [1, 2]
    assert len(notes.notes) == 1 and "same data" in notes.notes[0] and "training and validation" in notes.notes[0]

    load_pair = Split.load_pair

    def noisier(self, spec, rng):
        pair = load_pair(self, spec, rng)
        pair.source.points[:] += np.float32(0.01)
        return pair

    monkeypatch.setattr(Split, "load_pair", noisier)
    with pytest.raises(RegbenchError, match="other train_data, val_data"):
        train(options(out, epochs=3, resume=True))


def test_the_command_line_trains_and_reports(cache, tmp_path) -> None:
    args = ["train", "--method", "posdiffnet-nodiff", "--split", "sim-train", "--epochs", "1", "--limit", "1",
            "--out", str(tmp_path / "cli"), "--threads", "1"]
    args += [x for k, v in TINY.items() for x in ("-o", f"{k}={v}")]
    args += [x for k, v in SIM.items() for x in ("-s", f"{k}={v}")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "cli" / "epoch-001.pt").is_file() and (tmp_path / "cli" / "best.pt").is_file()
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 2 and "--resume" in again.output


@pytest.mark.parametrize("args, message", [
    (["--method", "icp-p2l"], "not a learned method"),
    (["--method", "posdiffnet", "--epochs", "0"], "--epochs must be >= 1"),
    (["--method", "posdiffnet", "--preset", "huge"], "expected one of paper, reference, mini"),
    (["--method", "posdiffnet", "--resume"], "nothing to resume"),
    (["--method", "posdiffnet", "-o", "checkpoint=some.pt"], "does not fine-tune"),
])
def test_bad_input_is_a_one_line_error(cache, tmp_path, args, message) -> None:
    result = CliRunner().invoke(main, ["train", "--split", "sim-train", "--out", str(tmp_path / "x"), *args,
                                       *[x for k, v in SIM.items() for x in ("-s", f"{k}={v}")]])
    assert result.exit_code == 2 and message in result.output, result.output
    assert result.output.startswith("error: ") and result.output.count("\n") == 1


@pytest.mark.parametrize("name, ablation", [("posdiffnet", "full"), ("posdiffnet-nodiff", "nodiff")])
def test_shipped_weights_exist_are_small_and_load_by_default(name, ablation) -> None:
    path = WEIGHTS_DIR / SHIPPED_WEIGHTS[ablation]
    assert path.is_file() and path.stat().st_size <= 20 * 2**20
    data = torch.load(path, map_location="cpu", weights_only=True)
    assert data["ablation"] == ablation and data["preset"] == "mini" and "trainer" not in data
    assert data["extra"]["trained_by"] == "regbench train" and data["extra"]["train_split"] == "sim-train"
    rng = np.random.default_rng(0)
    from .conftest import structured_scene

    cloud = structured_scene(rng, 4000)
    method = methods.get(name)()
    est = method.register(cloud, cloud + np.float32([0.3, 0.0, 0.0]))
    assert est.info["weights"] == f"shipped {path.name}" and "weights_note" not in est.info
    other = methods.get(name)(config_mod.build(methods.get(name).Config, {"preset": "reference"}))
    assert other.model is not None and other._weights == UNTRAINED and "preset 'mini'" in other._note
    forced = methods.get(name)(config_mod.build(methods.get(name).Config, {"checkpoint": "random"}))
    assert forced.model is not None and forced._weights == UNTRAINED


@pytest.mark.parametrize("name, ablation", [("posdiffnet", "full"), ("posdiffnet-nodiff", "nodiff")])
def test_paper_setting_weights_load_for_1024_points(name, ablation) -> None:
    """The weights trained with 1024 points per cloud: by ``-o max_points=1024``, or chosen on the first pair when
    the input clouds have at most 1024 points (the *-paper splits); full scans keep the full-scan weights."""
    from regbench.methods.posdiffnet.method import PAPER_SETTING_WEIGHTS

    from .conftest import structured_scene

    paper = WEIGHTS_DIR / PAPER_SETTING_WEIGHTS[ablation]
    assert paper.is_file() and paper.stat().st_size <= 20 * 2**20
    data = torch.load(paper, map_location="cpu", weights_only=True)
    assert data["ablation"] == ablation and data["preset"] == "mini"
    budget = methods.get(name)(config_mod.build(methods.get(name).Config, {"max_points": "1024"}))
    assert budget.model is not None and budget._weights == f"shipped {paper.name}"
    small = structured_scene(np.random.default_rng(1), 900)
    auto = methods.get(name)()
    auto.warm_up()  # built before any pair: the full-scan weights
    assert auto._weights == f"shipped {SHIPPED_WEIGHTS[ablation]}"
    est = auto.register(small, small + np.float32([0.3, 0.0, 0.0]))
    assert est.info["weights"] == f"shipped {paper.name}"


def test_every_learned_method_follows_the_protocol() -> None:
    from regbench.methods.posdiffnet.config import VARIANTS
    from regbench.train.protocol import is_trainable

    learned = [n for n in methods.names() if n.startswith("posdiffnet")]
    assert len(learned) == len(VARIANTS) and all(is_trainable(methods.get(n)) for n in learned)
    assert not is_trainable(methods.get("icp-p2l"))
    assert os.path.basename(str(WEIGHTS_DIR)) == "weights"


def test_validation_scores_pairs_with_an_initial_guess_as_a_benchmark_run_does() -> None:
    """With T_init != I a benchmark run scores ``estimate @ T_init`` against the split's T_gt (worker.py);
    validation must give the same numbers, not the errors of the moved-frame estimate."""
    from regbench import se3
    from regbench.metrics.pose_error import pair_errors
    from regbench.train.data import TrainPair
    from regbench.train.trainer import validate

    rng = np.random.default_rng(3)
    T_gt = se3.make_T(se3.euler_zyx_to_R(0.3, 0.02, -0.01), [4.0, -1.0, 0.2])  # the split's ground truth
    T_init = se3.make_T(se3.euler_zyx_to_R(0.25, 0.0, 0.0), [3.0, 0.5, 0.0])  # the split's initial guess
    T_est = se3.make_T(se3.euler_zyx_to_R(0.04, 0.01, 0.0), [1.2, -1.1, 0.1])  # what the method returns

    class Val:
        def __len__(self) -> int:
            return 1

        def validation_pair(self, k, seed):
            points = rng.normal(size=(10, 3)).astype(np.float32)
            return TrainPair("p", se3.apply(T_init, points), points, T_gt @ se3.inv(T_init), T_init)

    class Method:
        def estimate(self, model, source, target):
            from regbench.core import Estimate

            return Estimate(T_est)

    got = validate(Method(), torch.nn.Linear(1, 1), Val(), 0, TrainProgress(), 1)
    expected = pair_errors(T_est @ T_init, T_gt)  # worker.py: check_rigid(estimate.T) @ pair.T_init vs pair.T_gt
    dt = np.array([expected[f"dt_{a}_m"] for a in "xyz"])
    assert got["val_rte_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(dt**2))))
    assert got["val_rte_median_m"] == pytest.approx(float(expected["rte_m"]))


def test_one_trainer_per_folder_at_once(cache, tmp_path) -> None:
    """Two `regbench train` into one --out both finished and one model was lost: the folder has an owner lock."""
    from regbench.runs.folder import OwnerLock

    out = tmp_path / "owned"
    with OwnerLock(out), pytest.raises(RegbenchError, match="in use by another regbench process"):
        train(options(out, epochs=1))
    assert not list(out.glob("epoch-*.pt"))


def test_resume_falls_back_to_the_last_good_epoch(full_run, tmp_path) -> None:
    """A truncated last epoch file (a crash in the middle of a copy, a full disk) or another run's file in its
    place made --resume a traceback: the epoch before it is resumed from, with a warning, and the result is the
    uninterrupted run's."""
    from regbench.errors import DataWarning

    out = tmp_path / "damaged"
    with pytest.raises(KeyboardInterrupt):
        train(options(out), StopAfter(2))
    last = out / "epoch-002.pt"
    last.write_bytes(last.read_bytes()[:1000])
    notes = Notes()
    with pytest.warns(DataWarning, match="epoch-002.pt cannot be resumed from .*passed over"):
        resumed = train(options(out, resume=True), notes)
    assert any("resuming from epoch 1" in n for n in notes.notes), notes.notes
    assert [r["train_loss"] for r in resumed.history] == [r["train_loss"] for r in full_run.history]
    a, b = state(out / "epoch-003.pt"), state(full_run.out / "epoch-003.pt")
    assert all(torch.equal(v, b["state_dict"][k]) for k, v in a["state_dict"].items())
