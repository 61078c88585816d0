"""Split definitions: fixed configs, disjointness and the shifts each OOD split makes."""

import pytest

from fmb_tasks import language, splits


def test_eval_splits_have_fifty_fixed_configs():
    for split in splits.EVAL_SPLITS:
        assert splits.num_configs(split) == 50
        assert splits.episode_config(split, 7) == splits.episode_config(split, 7)
        with pytest.raises(ValueError, match="0..49"):
            splits.episode_config(split, 50)


def test_train_has_twelve_named_scene_variations_cycled_by_index():
    variations = splits.train_scene_variations()
    assert len(variations) == 12 and len({v.name for v in variations}) == 12
    for index in (0, 5, 11, 12, 30, 1199):
        assert splits.episode_config("train", index).scene == variations[index % 12]


def test_unknown_split_lists_valid_ones():
    with pytest.raises(ValueError, match="in_domain, ood_object"):
        splits.episode_config("validation", 0)


def test_ood_splits_shift_what_they_claim():
    train_cups = {name for name, _ in splits.cup_instances("train")}
    ood_cups = {name for name, _ in splits.cup_instances("ood")}
    assert not train_cups & ood_cups
    train_textures = set(splits.TRAIN_TABLE_TEXTURES)
    for i in range(50):
        in_domain = splits.episode_config("in_domain", i)
        ood_object = splits.episode_config("ood_object", i)
        ood_scene = splits.episode_config("ood_scene", i)
        both = splits.episode_config("ood_object_scene", i)
        assert in_domain.cup_instance in train_cups
        assert in_domain.scene.table_texture in train_textures
        assert ood_object.cup_instance in ood_cups
        assert ood_object.scene.table_texture in train_textures
        assert ood_scene.cup_instance in train_cups
        assert ood_scene.scene.table_texture not in train_textures
        assert ood_scene.scene.lighting not in splits.TRAIN_LIGHTINGS
        assert ood_scene.scene.background not in splits.TRAIN_BACKGROUNDS
        assert both.cup_instance in ood_cups and both.scene.table_texture not in train_textures


def test_in_domain_draws_differ_from_train():
    train = {splits.episode_config("train", i).cup_xy for i in range(200)}
    assert not train & {splits.episode_config("in_domain", i).cup_xy for i in range(50)}


def test_every_family_appears_in_each_eval_split_pool():
    for distribution in ("train", "ood"):
        families = {params.family for _, params in splits.cup_instances(distribution)}
        assert families == set(splits.CUP_FAMILIES)


def test_instructions_tokenize_and_name_the_cup_and_colour():
    for split in splits.SPLITS:
        config = splits.episode_config(split, 3)
        assert config.cup.display_name() in config.instruction
        assert config.platform_colour in config.instruction
        tokens = language.tokenize(config.instruction)
        assert tokens.shape == (language.MAX_TOKENS,) and (tokens > 0).sum() == len(
            config.instruction.split())
    with pytest.raises(ValueError, match="vocabulary"):
        language.tokenize("carry the teapot")
