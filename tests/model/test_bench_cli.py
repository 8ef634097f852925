import json

from typer.testing import CliRunner

from momworld.cli.main import app


def test_bench_planner_prints_one_json_line():
    result = CliRunner().invoke(app, ["bench", "planner", "--preset", "tiny", "--repeats", "1",
                                      "--threads", "1"])
    assert result.exit_code == 0, result.output
    line = json.loads(result.output.strip().splitlines()[-1])
    assert line["candidates"] == 64 and line["batch_size"] == 1 and line["device"] == "cpu"
    assert set(line["latency_ms"]) == {"encoder", "molwm", "scoring", "moflow"}
    assert line["total_ms_per_scene"] > 0 and line["threads"] == 1
    from momworld.model.precision import cpu_has_fast_bf16

    assert line["cpu"]["isa"] and line["cpu"]["fast_bf16"] == cpu_has_fast_bf16()


def test_bench_planner_bad_preset_is_a_usage_error():
    result = CliRunner().invoke(app, ["bench", "planner", "--preset", "mars"])
    assert result.exit_code != 0


def test_bench_planner_camera_splits_the_encoder():
    """A camera config: the encoder is timed as backbone + lifting, CPU shares sum to 1."""
    result = CliRunner().invoke(app, [
        "bench", "planner", "--preset", "tiny", "--repeats", "1", "--threads", "1",
        "--image-size", "32x96", "--set", "model.encoder.kind=camera",
        "--set", "model.encoder.camera.backbone=resnet18", "--set", "model.encoder.camera.width=8"])
    assert result.exit_code == 0, result.output
    line = json.loads(result.output.strip().splitlines()[-1])
    parts = line["latency_ms"]
    assert set(parts) == {"encoder", "backbone", "lifting", "molwm", "scoring", "moflow"}
    assert abs(parts["encoder"] - parts["backbone"] - parts["lifting"]) < 0.02
    assert set(line["cpu_share"]) == {"backbone", "lifting", "molwm", "scoring", "moflow"}
    assert abs(sum(line["cpu_share"].values()) - 1.0) < 1e-3 and line["image_size"] == "32x96"
