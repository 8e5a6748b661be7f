"""What training does on a GPU, checked here without one: bfloat16 only where it is native, deterministic
CUDA kernels for the run (restored after), out of memory as one line, a thesis run on the CPU said,
a run begun on a GPU resumed on this machine, one MPS device."""

from __future__ import annotations

import pytest
import torch

from leafkit.cli import main
from leafkit.detect import train as train_mod
from leafkit.detect.infer import load_checkpoint, resolve_device, save_checkpoint
from leafkit.detect.toy import make_shapes_dataset
from leafkit.detect.train import amp_enabled, cpu_warning, cuda_determinism, get_config, memory_hint, train
from leafkit.errors import DeviceError

CUDA = torch.device("cuda")  # a device object needs no GPU; nothing here runs on it


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_shapes_dataset(tmp_path_factory.mktemp("toyset"), n_train=8, n_test=4, seed=3)


def _cfg(**kw):
    return get_config("smoke", **{"epochs": 1, "img_size": 64, "width": 0.25, "batch_size": 4, "threads": 2, **kw})


@pytest.mark.parametrize("capability, native", [((6, 0), False), ((7, 5), False), ((8, 0), True), ((9, 0), True)])
def test_auto_bfloat16_on_cuda_only_where_it_is_native(monkeypatch, capability, native):
    asked = []
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda d=None: asked.append(d) or capability)
    # is_bf16_supported() says yes for the emulated bfloat16 of a T4 or V100: it must not decide
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert amp_enabled("auto", torch.device("cuda:1")) is native
    assert asked == [torch.device("cuda:1")]  # the training device, not GPU 0
    assert amp_enabled("off", CUDA) is False and amp_enabled("bf16", CUDA) is True


def test_cuda_determinism_for_the_block_then_restored():
    cudnn = torch.backends.cudnn
    before = (cudnn.deterministic, cudnn.benchmark, torch.are_deterministic_algorithms_enabled())
    cudnn.benchmark = True
    try:
        with cuda_determinism(CUDA):
            assert cudnn.deterministic is True and cudnn.benchmark is False
            assert torch.are_deterministic_algorithms_enabled()
            assert torch.is_deterministic_algorithms_warn_only_enabled()  # a kernel without one warns, not stops
        assert cudnn.benchmark is True and cudnn.deterministic == before[0]
        assert torch.are_deterministic_algorithms_enabled() == before[2]
        with cuda_determinism(torch.device("cpu")):  # the CPU's kernels are deterministic already: untouched
            assert cudnn.benchmark is True and torch.are_deterministic_algorithms_enabled() == before[2]
    finally:
        cudnn.benchmark = before[1]


def test_out_of_memory_is_one_line_that_says_what_to_change():
    cfg = get_config("thesis")
    with pytest.raises(DeviceError) as e, memory_hint(cfg, CUDA, amp=False):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")
    msg = str(e.value)
    assert "out of memory" in msg and "batch 16 at 736" in msg and "--batch-size 8" in msg and "--amp bf16" in msg
    assert "\n" not in msg
    with pytest.raises(DeviceError, match="--batch-size 4"), memory_hint(_cfg(batch_size=8), torch.device("cpu"), amp=True):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: can't allocate memory")
    with pytest.raises(RuntimeError, match="something else"), memory_hint(cfg, CUDA, amp=False):
        raise RuntimeError("something else")  # other errors pass through as they are


def test_out_of_memory_in_training_leaves_no_half_run(toy, tmp_path, monkeypatch):
    import leafkit.detect.loss as loss_mod

    def oom(*a, **k):
        raise torch.OutOfMemoryError("CUDA out of memory")

    monkeypatch.setattr(loss_mod, "yolo_loss", oom)
    out = tmp_path / "run"
    with pytest.raises(DeviceError, match="out of memory training smoke"):
        train(toy, _cfg(), out, progress=False)
    assert not (out / "model.pt").exists() and not (out / "last.pt").exists()


def test_a_thesis_configuration_on_the_cpu_is_said(toy, tmp_path, monkeypatch):
    cpu = torch.device("cpu")
    assert "meant for a GPU" in cpu_warning(get_config("thesis"), cpu)
    assert "weeks" in cpu_warning(get_config("thesis-multistep"), cpu)
    assert cpu_warning(get_config("thesis"), CUDA) is None and cpu_warning(get_config("quick"), cpu) is None
    # train() says it before anything is read
    said = []
    monkeypatch.setattr(train_mod, "cpu_warning", lambda cfg, dev: "GPU config on the CPU")
    train(toy, _cfg(), tmp_path / "r", progress=False, log=said.append)
    assert said[0] == "GPU config on the CPU"


def test_a_run_begun_on_a_gpu_resumes_on_this_machine(toy, tmp_path, capsys):
    out = tmp_path / "run"
    train(toy, _cfg(), out, progress=False)
    state = load_checkpoint(out / "last.pt")
    state["config"]["device"] = "cuda:1"  # as a run begun on a GPU machine's second GPU saved it
    from leafkit.detect.infer import model_from_checkpoint

    save_checkpoint(out / "last.pt", model_from_checkpoint(state, out / "last.pt"),
                    {k: v for k, v in state.items() if k not in ("state_dict", "sections", "anchors")})
    rc = main(["train", "--data", str(toy), "--out", str(out), "--resume", "--epochs", "2"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert load_checkpoint(out / "model.pt")["metrics"]["device"] == str(resolve_device("auto"))
    assert load_checkpoint(out / "model.pt")["config"]["device"] == "auto"
    assert "resuming" in err and "'cuda:1' -> 'auto'" in err  # said
    # a device this machine has stays the run's own (an explicit cpu stays cpu, also beside a GPU)
    out2 = tmp_path / "run2"
    train(toy, _cfg(device="cpu"), out2, progress=False)
    assert main(["train", "--data", str(toy), "--out", str(out2), "--resume", "--epochs", "2"]) == 0
    assert load_checkpoint(out2 / "model.pt")["config"]["device"] == "cpu"
    # the optimizer's state in last.pt is on the CPU (a GPU run's loads with a bare torch.load anywhere)
    opt = torch.load(out / "last.pt", weights_only=True)["optimizer"]
    tensors = [v for s in opt["state"].values() for v in s.values() if isinstance(v, torch.Tensor)]
    assert tensors and all(t.device.type == "cpu" for t in tensors)


def test_one_mps_device(monkeypatch):
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: True)
    assert resolve_device("mps") == torch.device("mps") and resolve_device("mps:0") == torch.device("mps:0")
    with pytest.raises(DeviceError, match="one MPS device"):
        resolve_device("mps:1")


def test_uint8_batches_give_the_same_floats(toy):
    import numpy as np

    from leafkit.detect.data import Augment, YoloDataset

    ds = YoloDataset(toy, "train", 64, Augment(0.18, 0.12, 0.16, 0.5))
    floats = list(ds.batches(3, np.random.default_rng([0, 1]), shuffle=True))
    ints = list(ds.batches(3, np.random.default_rng([0, 1]), shuffle=True, as_uint8=True))
    assert len(floats) == len(ints) == 3
    for (xf, tf, i_f), (xi, ti, ii) in zip(floats, ints, strict=True):
        assert xi.dtype == torch.uint8 and xf.dtype == torch.float32
        assert torch.equal(xi.float().div_(255.0), xf)  # bit for bit: what the GPU computes from the bytes
        assert torch.equal(tf, ti) and list(i_f) == list(ii)


def test_prefetch_keeps_the_order_raises_where_it_failed_and_stops_with_the_consumer():
    import threading
    import time

    from leafkit.detect.data import Prefetch

    assert list(Prefetch(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield 1
        yield 2
        raise ValueError("bad image 3")

    got = []
    with pytest.raises(ValueError, match="bad image 3"):
        for item in Prefetch(failing()):
            got.append(item)
    assert got == [1, 2]

    drawn = []

    def endless():
        i = 0
        while True:
            drawn.append(i)
            yield i
            i += 1

    it = Prefetch(endless(), depth=2)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()  # what leaving training's `with` block does
    deadline = time.monotonic() + 5
    while any(t.name == "leafkit-prefetch" for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(t.name == "leafkit-prefetch" for t in threading.enumerate())
    assert len(drawn) <= 3 + 2 + 1  # produced at most depth (+ the one in hand) ahead of the consumer


def test_a_failing_step_inside_the_with_block_stops_the_producer_though_the_traceback_lives():
    """As training uses it: a progress bar over the prefetcher, a step that raises, the exception kept
    (a notebook keeps the last one): leaving the `with` block has stopped the thread all the same."""
    import threading

    from leafkit.detect.data import Prefetch
    from leafkit.progress import tqdm

    def batches():
        i = 0
        while True:
            yield i
            i += 1

    kept = []
    try:
        with Prefetch(batches()) as src:
            for i in tqdm(src, total=100, disable=False, leave=False):
                if i == 2:
                    raise torch.OutOfMemoryError("CUDA out of memory")
    except torch.OutOfMemoryError as exc:
        kept.append(exc)  # its traceback holds the bar, which holds the prefetcher
    assert kept and not any(t.name == "leafkit-prefetch" and t.is_alive() for t in threading.enumerate())


def test_helpers_take_a_device_name_as_well():
    cudnn = torch.backends.cudnn
    with cuda_determinism("cuda:0"):
        assert cudnn.deterministic is True
    assert "meant for a GPU" in cpu_warning(get_config("thesis"), "cpu")
    with pytest.raises(DeviceError, match="cuda:0: out of memory"), memory_hint(get_config("thesis"), "cuda:0", False):
        raise torch.OutOfMemoryError("CUDA out of memory")
    # cuDNN's and MPS's own words for it, and the hint for a resumed run (which keeps its batch size)
    for words in ("CUDNN_STATUS_ALLOC_FAILED", "MPS backend out of memory (MPS allocated: 1.2 GB)"):
        with pytest.raises(DeviceError, match="--force"), memory_hint(get_config("thesis"), CUDA, False, resumed=True):
            raise RuntimeError(words)
