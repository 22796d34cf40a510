"""Configuration: defaults, file, ``--set`` overrides, each checked against its field's declared type by
pydantic, with the perception section's options declared by the plugin."""

from __future__ import annotations

import dataclasses
import types
import typing

import pytest
from msgnav_plugins.perception.gt import GroundTruthConfig
from msgnav_plugins.perception.yolo_world import YoloWorldConfig
from pydantic import ValidationError

from msgnav_replay.config import (
    SECTIONS,
    ConfigError,
    KSSConfig,
    MSGNavConfig,
    VVDConfig,
    config_from_dict,
    declared_range,
    load_config,
)


def test_overrides_are_converted_as_their_fields_declare():
    config = load_config(None, ["vvd.radii=[0.5, 1]", "kss.top_k=12", "vvd.camera_height=2", "vlm.seed=null"])
    assert config.vvd.radii == (0.5, 1.0) and isinstance(config.vvd.radii[1], float)
    assert config.kss.top_k == 12
    assert config.vvd.camera_height == 2.0 and isinstance(config.vvd.camera_height, float)
    assert config.vlm.seed is None
    # A field whose default is None takes its declared type.
    assert load_config(None, ["vvd.ray_end_margin=0.15"]).vvd.ray_end_margin == 0.15
    assert load_config(None, ["vlm.api_base=http://127.0.0.1:8000/v1"]).vlm.api_base.endswith("/v1")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("graph.variant=nodes", "'graph.variant' expects 'm3dsg', 'node-only' or 'text', got str ('nodes')"),
        (
            "vlm.cache_policy=sometimes",
            "'vlm.cache_policy' expects 'read-write', 'read-only', 'refresh' or 'off'",
        ),
        ("vvd.ray_end_margin=wide", "'vvd.ray_end_margin' expects a valid number, got str ('wide')"),
        ('vvd.radii=[0.5, "far"]', "'vvd.radii[1]' expects a valid number, got str ('far')"),
        ("vvd.radii=0.5", "'vvd.radii' expects a list, got float (0.5)"),
        ("kss.top_k=true", "'kss.top_k' expects a valid integer, got bool (True)"),
        ("kss.top_k=2.5", "'kss.top_k' expects a valid integer, got float (2.5)"),
        ("kss.enabled=1", "'kss.enabled' expects a valid boolean, got int (1)"),
        ("vlm.seed=abc", "'vlm.seed' expects a valid integer, got str ('abc')"),
        ("seed=true", "'seed' expects a valid integer, got bool (True)"),
        ("kss=3", "'kss' is a config section, not a key"),
        ("nope.top_k=1", "unknown config section 'nope' (sections: perception, graph, kss,"),
        ("perception.plugin=nope", "'perception.plugin': unknown perception plugin 'nope'"),
    ],
)
def test_a_bad_override_names_the_key_and_what_it_expects(override, message):
    with pytest.raises(ConfigError) as raised:
        load_config(None, [override])
    assert message in str(raised.value) and str(raised.value).startswith(f"--set {override}: ")


def test_an_unknown_key_lists_the_valid_keys_of_its_section():
    with pytest.raises(ConfigError) as raised:
        load_config(None, ["kss.nope=1"])
    keys = ", ".join(f.name for f in dataclasses.fields(KSSConfig))
    assert (
        str(raised.value) == f"--set kss.nope=1: unknown config key 'kss.nope' (valid keys of [kss]: {keys})"
    )
    assert keys == "enabled, top_k, max_images, no_kss_images, self_edges"


def test_a_config_file_is_checked_the_same_way_and_each_problem_names_its_source(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[graph]\nvariant = "nodes"\n[kss]\ntop_k = 3\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: 'graph\.variant' expects 'm3dsg'"):
        load_config(path)
    with pytest.raises(ConfigError) as raised:  # both problems, each named by the layer that set it
        load_config(path, ["kss.top_k=many"])
    assert str(raised.value).split("; ") == [
        f"{path}: 'graph.variant' expects 'm3dsg', 'node-only' or 'text', got str ('nodes')",
        "--set kss.top_k=many: 'kss.top_k' expects a valid integer, got str ('many')",
    ]


def test_a_written_config_reads_back_equal():
    config = load_config(
        None,
        ["vvd.radii=[0.25]", "graph.variant=text", "vvd.snap_candidates=true", "perception.miss_rate=0.1"],
    )
    assert config_from_dict(config.to_dict()) == config


def test_fields_keep_their_docstrings_and_assignments_are_checked():
    assert VVDConfig.__pydantic_fields__["num_angles"].description == "K: candidates per circle."
    assert GroundTruthConfig.__pydantic_fields__["miss_rate"].description.startswith("Probability that")
    assert set(SECTIONS) == {
        "perception",
        "graph",
        "kss",
        "prompts",
        "vlm",
        "reasoning",
        "navigation",
        "vvd",
        "scoring",
    }
    config = MSGNavConfig()
    config.vvd.camera_height = 2  # an int sets a float
    assert isinstance(config.vvd.camera_height, float)
    with pytest.raises(ValidationError):
        config.kss.top_k = "many"
    with pytest.raises(ValidationError):
        dataclasses.replace(config.graph, variant="nodes")


def test_gt_options_are_set_as_perception_keys_as_before(tmp_path):
    path = tmp_path / "noise.toml"
    path.write_text("[perception]\nmiss_rate = 0.2\nmask_morphology_px = -1\n")
    config = load_config(path, ["perception.depth_noise_std=0.01"])
    assert isinstance(config.perception, GroundTruthConfig)
    assert (config.perception.miss_rate, config.perception.mask_morphology_px) == (0.2, -1)
    assert config.to_dict()["perception"] == {
        "plugin": "gt",
        "min_mask_pixels": 60,
        "seed": 0,
        "rooms": None,
        "room_types": ("bathroom", "bedroom", "dining room", "hallway", "kitchen", "living room", "office"),
        "room_margin": 0.01,
        "miss_rate": 0.2,
        "confusion_rate": 0.0,
        "mask_morphology_px": -1,
        "depth_noise_std": 0.01,
        "pose_drift_std": 0.0,
        "label_similarity": 0.65,
    }


def test_the_perception_keys_are_those_of_the_chosen_plugin_whatever_the_order(tmp_path):
    config = load_config(None, ["perception.device=cuda", "perception.plugin=yolo-world"])
    assert isinstance(config.perception, YoloWorldConfig) and config.perception.device == "cuda"
    path = tmp_path / "noise.toml"
    path.write_text("[perception]\nmiss_rate = 0.2\n")
    with pytest.raises(ConfigError) as raised:
        load_config(path, ["perception.plugin=yolo-world"])
    message = str(raised.value)
    assert message.startswith(
        f"{path}: unknown config key 'perception.miss_rate' (valid keys of [perception] "
    )
    assert (
        "with plugin 'yolo-world': plugin, min_mask_pixels, seed, rooms, room_types, room_margin, "
        "weights_dir," in message
    )


def test_a_manifest_from_before_plugin_options_rebuilds_dropping_the_other_plugins_options():
    # Manifests written when the core perception section held every built-in plugin's options list the
    # yolo-world keys beside the gt ones; the gt run they describe is rebuilt without them.
    written = MSGNavConfig().to_dict()
    written["perception"] |= {"weights_dir": None, "clip_model": "ViT-H-14", "device": "cpu"}
    rebuilt = config_from_dict(written)
    assert rebuilt.to_dict() == MSGNavConfig().to_dict()
    written["perception"]["no_such_option"] = 1  # anything else is still refused
    with pytest.raises(ConfigError, match="unknown config key 'perception.no_such_option'"):
        config_from_dict(written)


def test_a_protocol_profile_is_a_shipped_file_under_its_name_or_a_path(tmp_path):
    from msgnav_replay.config import protocol_names

    assert {"default", "msgnav-code", "paper"} <= set(protocol_names())
    code = load_config(protocol="msgnav-code")
    assert (code.protocol, code.scoring.success_rule) == ("msgnav-code", "any-stop")
    assert load_config().protocol == "default"
    # a later layer overrides the profile, and the profile keeps its name
    edited = load_config(protocol="msgnav-code", overrides=["scoring.success_rule=stop"])
    assert (edited.protocol, edited.scoring.success_rule) == ("msgnav-code", "stop")
    own = tmp_path / "mine.toml"
    own.write_text('[scoring]\nsuccess_rule = "any-stop"\n')
    assert load_config(protocol=str(own)).protocol == "mine"  # named after the file unless it says
    with pytest.raises(ConfigError, match="no such profile .*shipped: .*msgnav-code"):
        load_config(protocol="nonesuch")


def declares_range_or_choices(info) -> bool:
    """A bool, a Literal (with or without None), or a type with annotated_types bounds (a range)."""
    union = typing.get_origin(info.annotation) in (typing.Union, types.UnionType)
    kinds = (
        [a for a in typing.get_args(info.annotation) if a is not type(None)] if union else [info.annotation]
    )
    if all(kind is bool or typing.get_origin(kind) is typing.Literal for kind in kinds):
        return True
    return bool(info.metadata) or any(typing.get_origin(kind) is typing.Annotated for kind in kinds)


@pytest.mark.parametrize("section", [*SECTIONS.values(), GroundTruthConfig, YoloWorldConfig, MSGNavConfig])
def test_every_key_declares_its_range_or_its_choices(section):
    fields = {
        name: info
        for name, info in section.__pydantic_fields__.items()
        if not dataclasses.is_dataclass(info.annotation)
    }
    assert fields
    assert [name for name, info in fields.items() if not declares_range_or_choices(info)] == []


@pytest.mark.parametrize(
    ("override", "key", "value", "expected"),
    [
        ("navigation.walk_step_length=-1", "navigation.walk_step_length", "-1", "a value > 0"),
        ("navigation.walk_step_length=0", "navigation.walk_step_length", "0", "a value > 0"),
        ("graph.match_overlap=1.5", "graph.match_overlap", "1.5", "a value in [0, 1]"),
        ("perception.miss_rate=-0.1", "perception.miss_rate", "-0.1", "a value in [0, 1]"),
        ("kss.top_k=0", "kss.top_k", "0", "a value >= 1"),
        ("kss.max_images=-1", "kss.max_images", "-1", "a value >= 0"),  # 0: no key image
        ("vlm.max_retries=-1", "vlm.max_retries", "-1", "a value >= 0"),
        ("prompts.jpeg_quality=101", "prompts.jpeg_quality", "101", "a value in [0, 100]"),
        ("vvd.radii=[0.5, -1]", "vvd.radii[1]", "-1", "1 or more values, each > 0"),
        ("vvd.radii=[]", "vvd.radii", "[]", "1 or more values, each > 0"),
        ('vlm.model=""', "vlm.model", "''", "a non-empty text"),
        ("seed=-3", "seed", "-3", "a value >= 0"),
    ],
)
def test_a_value_out_of_range_names_the_key_the_value_and_the_range(override, key, value, expected):
    with pytest.raises(ConfigError) as raised:
        load_config(None, [override])
    assert str(raised.value) == f"--set {override}: '{key}' = {value} is out of range: expected {expected}"


def test_the_declared_ranges_read_as_words():
    assert declared_range(VVDConfig, "num_angles") == "a value >= 1"
    assert declared_range(VVDConfig, "camera_height") == "a value > 0"  # Positive | None
    assert declared_range(GroundTruthConfig, "label_similarity") == "a value in [-1, 1]"
