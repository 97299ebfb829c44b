"""Tests for ``core.data.captions.extra_captions``: captions of the ACCAD, CMU and DeepMimic clips.

The clip names and texts below are copied from ``extra-motion.tar.xz`` (its
listing, ``cmu/descriptions.csv`` and ``cmu/kitml-sentences-subjects-01-03.json``),
so the rules are tested on every real name without the archive.
"""

from __future__ import annotations

import dataclasses
import re

import pytest

from core.data.captions import (
    BANDAI_CONTENTS,
    EXTRA_ACTIONS,
    KNOWN_CONTENTS,
    ExtraCaption,
    captions_for,
    content_phrases,
    extra_captions,
    mirror_caption,
    mirror_extra,
    mirror_label,
)
from core.errors import CaptionError

# The 150 ACCAD file stems of extra-motion.tar.xz (extra-motion/accad/*.bvh), copied
# from the archive listing so that the test runs without it.
ACCAD_NAMES = [
    'Female1_A01_Stand', 'Female1_A02_Sway', 'Female1_A02_SwayT2',
    'Female1_A03_Swing', 'Female1_A03_SwingT2', 'Female1_A04_Look',
    'Female1_A05_PickUpBox', 'Female1_A06_LiftBox', 'Female1_A06_LiftBoxT2',
    'Female1_A07_Crouch', 'Female1_A08_CrouchToLie', 'Female1_A09_LieT2',
    'Female1_A10_LieToCrouch', 'Female1_A11_CrawlForward', 'Female1_A12_CrawlBackwards',
    'Female1_A13_Skipping', 'Female1_A14_StandToSkip', 'Female1_A15_SkipToStand',
    'Female1_B01_StandToWalk', 'Female1_B02_WalkToStand', 'Female1_B02_WalkToStandT2',
    'Female1_B03_Walk1', 'Female1_B04_StandToWalkBack', 'Female1_B05_WalkBackwards',
    'Female1_B06_WalkBackwardsToStand', 'Female1_B07_WalkBackwardsTurnForwards', 'Female1_B08_WalkBackwardsStopForwards',
    'Female1_B09_WalkTurnLeft90', 'Female1_B10_WalkTurnLeft45', 'Female1_B11_WalkTurnLeft135',
    'Female1_B12_WalkTurnRight90', 'Female1_B13_WalkTurnRight45', 'Female1_B14_WalkTurnRight135',
    'Female1_B15_WalkTurnAround180', 'Female1_B16_WalkTurnChangeDirection', 'Female1_B17_WalkToHopToWalk1',
    'Female1_B18_WalkToLeapToWalk', 'Female1_B19_WalkToPickUpBox', 'Female1_B20_WalkWithBox',
    'Female1_B21_PutDownBoxToWalk', 'Female1_B21_S2_PutDownBoxToWalk', 'Female1_B21_S3_PutDownBoxToWalk',
    'Female1_B22_SideStepLeft', 'Female1_B23_SideStepRight', 'Female1_B24_WalkToCrouch',
    'Female1_B25_CrouchToWalk', 'Female1_B26_WalkToSkip', 'Female1_B27_SkipToWalk1',
    'Female1_C02_RunToStand', 'Female1_C03_Run', 'Female1_C04_RunToWalk1',
    'Female1_C05_WalkToRun', 'Female1_C06_StandToRunBackwards', 'Female1_C07_RunBackwards',
    'Female1_C08_RunBackwardsToStand', 'Female1_C09_RunBackwardsTurnRunForward', 'Female1_C10_RunBackwardsStopRunForward',
    'Female1_C11_RunTurnLeft90', 'Female1_C12_RunTurnLeft45', 'Female1_C13_RunTurnLeft135',
    'Female1_C14_RunTurnRight90', 'Female1_C15_RunTurnRight45', 'Female1_C16_RunTurnRight135',
    'Female1_C17_RunTurnAround', 'Female1_C18_RunChangeDirection', 'Female1_C19_RunToHopToWalk',
    'Female1_C20_RunToJumpToWalk', 'Female1_C21_RunToPickUpBox', 'Female1_C21_S2_RunToPickUpBox',
    'Female1_C22_RunWithBox', 'Female1_C23_PutDownBoxToRun', 'Female1_C24_SideStepLeft',
    'Female1_C25_SideStepRight', 'Female1_C26_RunToCrouch', 'Female1_C27_CrouchToRun1',
    'Female1_D1_Urban', 'Female1_D2_Wait', 'Female1_D3_ConversationGestures',
    'Female1_D4_RandomStuff', 'Female1_D5_RandomStuff2', 'Female1_D6_CartWheel',
    'Male1_A10_LieToCrouch', 'Male1_A11_CrawlForward', 'Male1_A12_CrawlBackward',
    'Male1_A13_Skipping', 'Male1_A14_StandToSkip', 'Male1_A15_SkipToStand_Take_001',
    'Male1_A1_Stand', 'Male1_A2_Sway', 'Male1_A3_SwingArms',
    'Male1_A4_LookAround', 'Male1_A5_PickUpBox', 'Male1_A6_LiftBox',
    'Male1_A7_Crouch', 'Male1_A8_CrouchToLie', 'Male1_A9_LieDown',
    'Male1_B10_WalkTurnLeft45', 'Male1_B11_WalkTurnLeft135', 'Male1_B12_WalkTurnRight90',
    'Male1_B13_WalkTurnRight45', 'Male1_B14_WalkTurnRight135', 'Male1_B15_WalkTurnAround',
    'Male1_B16_WalkTrunChange', 'Male1_B17_Walk2Hop2Walk', 'Male1_B18_Walk2Leap2Walk',
    'Male1_B19_WalkToPickUpBox_Working', 'Male1_B1_StandToWalk', 'Male1_B20_WalkWithBox',
    'Male1_B21_PutDownBoxToWalk', 'Male1_B22_SideStepLeft', 'Male1_B23_SideStepRight',
    'Male1_B24_WalkToCrouch', 'Male1_B25_CrouchToWalk', 'Male1_B26_WalkToSkip',
    'Male1_B27_SkipToWalk', 'Male1_B2_WalkToStand', 'Male1_B3_Walk',
    'Male1_B4_StandToWalkBack', 'Male1_B5_WalkBackToStand', 'Male1_B6_WalkBackwards',
    'Male1_B7_WalkBackTurnForward', 'Male1_B8_WalkBackToForward', 'Male1_B9_WalkToTurnLeft90',
    'Male1_C01_StandToRun', 'Male1_C02_RunToStand', 'Male1_C03_Run',
    'Male1_C04_RunToWalk', 'Male1_C05_WalkToRun', 'Male1_C06_StandToRunBack',
    'Male1_C07_RunBack', 'Male1_C08_RunBackToStand', 'Male1_C09_RunBackTurnRunForward',
    'Male1_C10_RunBackStopRunForward', 'Male1_C11_RunTurnLeft90', 'Male1_C12_RunTurnLeft45',
    'Male1_C13_RunTurnLeft135', 'Male1_C14_RunTurnRight90', 'Male1_C15_RunTurnRight45',
    'Male1_C16_RunTurnRight135', 'Male1_C17_RunTurnAround', 'Male1_C18_RunTurnChangeDirection',
    'Male1_C19_Run2Hop2Walk', 'Male1_C20_Run2Jump2Walk', 'Male1_C21_RunToPickupBox',
    'Male1_C22_RunWithBox', 'Male1_C23_PutDownBoxToRun', 'Male1_C24_QuickSideStepLeft',
    'Male1_C25_QuickSideStepRight', 'Male1_C26_RunToCrouch', 'Male1_C27_CrouchToRun',
]
# The 20 DeepMimic clip stems (extra-motion/deepmimic/*.txt but humanoid3d_character).
DEEPMIMIC_NAMES = [
    'humanoid3d_backflip', 'humanoid3d_cartwheel', 'humanoid3d_crawl',
    'humanoid3d_dance_a', 'humanoid3d_dance_b', 'humanoid3d_dance_spin',
    'humanoid3d_getup_facedown', 'humanoid3d_getup_faceup', 'humanoid3d_jog',
    'humanoid3d_jump', 'humanoid3d_kick', 'humanoid3d_punch',
    'humanoid3d_roll', 'humanoid3d_run', 'humanoid3d_sideflip',
    'humanoid3d_spin', 'humanoid3d_spinkick', 'humanoid3d_stealthy_walk',
    'humanoid3d_walk', 'humanoid3d_zombie_walk',
]
# extra-motion/cmu/descriptions.csv, every row.
CMU_DESCRIPTIONS = {
    '01_01': 'playground - forward jumps, turn around',
    '01_02': 'playground - climb',
    '01_03': 'playground - climb, hang, swing',
    '01_04': 'playground - climb',
    '01_05': 'playground - climb, go under',
    '01_06': 'playground - climb, sit, dangle legs, descend',
    '01_07': 'playground - climb, sit, dangle legs, jump down',
    '01_08': 'playground - climb, sit, dangle legs, rock back, lower self to ground',
    '01_09': 'playground - climb, hang, hold self up with arms straight, swing, drop, sit, dangle legs, go under',
    '01_10': 'playground - climb, swing, lean back, drop',
    '01_11': 'playground - climb, hang, lean over, jump down',
    '01_12': 'playground - climb, pull up, dangle, sit, lower self to ground',
    '01_13': 'playground - climb, go under, jump down',
    '01_14': 'playground - climb, jump down, dangle, legs push off against',
    '02_01': 'walk',
    '02_02': 'walk',
    '02_03': 'run/jog',
    '02_04': 'jump, balance',
    '02_05': 'punch/strike',
    '02_06': 'bend over, scoop up, rise, lift arm',
    '02_07': 'swordplay',
    '02_08': 'swordplay',
    '02_09': 'swordplay',
    '02_10': 'wash self',
    '03_01': 'walk on uneven terrain',
    '03_02': 'walk on uneven terrain',
    '03_03': 'walk on uneven terrain',
    '03_04': 'walk on uneven terrain',
}
# extra-motion/cmu/kitml-sentences-subjects-01-03.json: each trial's "text" entries.
CMU_SENTENCES = {
    '01_01': ('A person hops forward with both feet for 4 hops, turns around hops back, turns around and hops forward for 3 hops again.',),
    '01_03': ('A person doing sport by climbing up a ladder and hanging at a bar.',),
    '01_07': ('A person climbs a ladder.',),
    '02_06': ('A person repeatedly picks something up from the floor and holds the object high above.',),
    '02_09': ('A person is doing sidewards punches like with paddle at ping-pong.',),
    '02_10': ('Person taking a hand shower',),
}

_WORD = {"left": re.compile(r"\bleft\b"), "right": re.compile(r"\bright\b")}
_NEUTRAL = ("a person ", "someone ", "somebody ", "the person ", "a human ")


def _clips():
    yield from (("accad", name, None, ()) for name in ACCAD_NAMES)
    yield from (("deepmimic", name, None, ()) for name in DEEPMIMIC_NAMES)
    yield from (("cmu", t, d, CMU_SENTENCES.get(t, ())) for t, d in CMU_DESCRIPTIONS.items())


ALL_CLIPS = list(_clips())


def _well_formed(text: str) -> bool:
    return text == " ".join(text.split()) and text == text.lower() and text[-1].isalnum()


def test_the_copied_names_are_the_archive_counts():
    assert len(set(ACCAD_NAMES)) == 150
    assert len(set(DEEPMIMIC_NAMES)) == 20
    assert len(CMU_DESCRIPTIONS) == 28
    assert len(CMU_SENTENCES) == 6 and set(CMU_SENTENCES) <= set(CMU_DESCRIPTIONS)


@pytest.mark.parametrize("source,name,description,sentences", ALL_CLIPS)
def test_every_clip_gives_actions_and_captions(source, name, description, sentences):
    result = extra_captions(source, name, description, sentences)
    assert isinstance(result, ExtraCaption)
    assert result.actions and set(result.actions) <= KNOWN_CONTENTS
    assert all(a != b for a, b in zip(result.actions, result.actions[1:]))
    assert len(result.captions) == 8 and len(set(result.captions)) == 8
    assert all(_well_formed(c) for c in result.captions), result.captions
    if len(result.actions) > 1:
        generated = result.captions[len(sentences):]
        assert all("then" in c for c in generated), generated


def test_extra_caption_is_frozen():
    result = extra_captions("accad", "Male1_C04_RunToWalk")
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.actions = ()


@pytest.mark.parametrize("name,actions", [
    ("Female1_C19_RunToHopToWalk", ("run", "hop", "walk")),
    ("Male1_C19_Run2Hop2Walk", ("run", "hop", "walk")),
    ("Male1_B18_Walk2Leap2Walk", ("walk", "leap", "walk")),
    ("Female1_C20_RunToJumpToWalk", ("run", "jump", "walk")),
    ("Female1_B03_Walk1", ("walk",)),
    ("Female1_A02_SwayT2", ("sway",)),
    ("Male1_A3_SwingArms", ("swing-arms",)),
    ("Female1_B21_S2_PutDownBoxToWalk", ("put-down", "walk")),
    ("Male1_A15_SkipToStand_Take_001", ("skip", "stand")),
    ("Male1_B19_WalkToPickUpBox_Working", ("walk", "pick-up")),
    ("Male1_C21_RunToPickupBox", ("run", "pick-up")),
    ("Female1_B12_WalkTurnRight90", ("walk-turn-right",)),
    ("Male1_B9_WalkToTurnLeft90", ("walk", "turn-left")),
    ("Female1_C11_RunTurnLeft90", ("run-turn-left",)),
    ("Female1_B15_WalkTurnAround180", ("walk", "turn-around")),
    ("Male1_B16_WalkTrunChange", ("walk", "change-direction")),
    ("Female1_B16_WalkTurnChangeDirection", ("walk", "change-direction")),
    ("Female1_B08_WalkBackwardsStopForwards", ("walk-back", "stand", "walk")),
    ("Male1_B8_WalkBackToForward", ("walk-back", "walk")),
    ("Male1_C10_RunBackStopRunForward", ("run-back", "stand", "run")),
    ("Female1_C09_RunBackwardsTurnRunForward", ("run-back", "turn-around", "run")),
    ("Male1_B22_SideStepLeft", ("walk-left",)),
    ("Male1_C25_QuickSideStepRight", ("walk-right",)),
    ("Female1_B20_WalkWithBox", ("carry",)),
    ("Male1_C22_RunWithBox", ("carry-run",)),
    ("Female1_D6_CartWheel", ("cartwheel",)),
    ("Male1_A8_CrouchToLie", ("crouch", "lie-down")),
    ("Female1_A12_CrawlBackwards", ("crawl-back",)),
    ("Female1_D2_Wait", ("idle",)),
])
def test_accad_names_read_as_actions(name, actions):
    assert extra_captions("accad", name).actions == actions


@pytest.mark.parametrize("name,actions", [
    ("humanoid3d_cartwheel", ("cartwheel",)),
    ("humanoid3d_spinkick", ("spinkick",)),
    ("humanoid3d_stealthy_walk", ("sneak",)),
    ("humanoid3d_zombie_walk", ("zombie-walk",)),
    ("humanoid3d_dance_a", ("dance",)),
    ("humanoid3d_getup_facedown", ("get-up-face-down",)),
    ("humanoid3d_punch", ("punch",)),
])
def test_deepmimic_names_read_as_actions(name, actions):
    assert extra_captions("deepmimic", name).actions == actions


def test_a_sequence_reads_with_then():
    subjects = ("a man ", "a guy ", "the man ", "a person ", "someone ")
    result = extra_captions("accad", "Male1_C19_Run2Hop2Walk", n=12)
    for caption in result.captions:
        subject = next(s for s in subjects if caption.startswith(s))
        first, second, third = re.split(r", then | and then ", caption[len(subject):])
        assert first in content_phrases("run")
        assert second in content_phrases("hop")
        assert third in content_phrases("walk")


def test_performer_subjects_and_no_style_words():
    for caption in extra_captions("accad", "Female1_A07_Crouch", n=10).captions:
        assert not caption.startswith(("a man", "the man", "a guy")), caption
    for caption in extra_captions("accad", "Male1_A7_Crouch", n=10).captions:
        assert not caption.startswith(("a woman", "the woman", "a lady")), caption
    for caption in extra_captions("deepmimic", "humanoid3d_jump", n=10).captions:
        assert caption.startswith(_NEUTRAL), caption
    style_words = {"happily", "sadly", "angrily", "proudly", "energetically", "elderly", "tired", "old"}
    for source, name, description, sentences in ALL_CLIPS:
        for caption in extra_captions(source, name, description, sentences).captions:
            assert not style_words & set(caption.split()), caption


def test_cmu_captions_start_with_the_sentences_and_the_description():
    result = extra_captions("cmu", "01_07", CMU_DESCRIPTIONS["01_07"], CMU_SENTENCES["01_07"])
    assert result.captions[0] == "a person climbs a ladder"
    assert result.captions[1] == "a person on a playground climbs, then sits, then dangles the legs, then jumps down"
    assert result.actions == ("climb", "sit", "jump-down")
    result = extra_captions("cmu", "02_10", CMU_DESCRIPTIONS["02_10"], CMU_SENTENCES["02_10"])
    assert result.captions[:2] == ("a person taking a hand shower", "a person washes")
    assert extra_captions("cmu", "03_01", CMU_DESCRIPTIONS["03_01"]).captions[0] == \
        "a person walks on uneven terrain"
    assert extra_captions("cmu", "02_05", "punch/strike").actions == ("punch",)


def test_cmu_without_a_description_reads_its_sentences():
    result = extra_captions("cmu", "01_01", None, CMU_SENTENCES["01_01"])
    assert result.actions == ("jump", "turn-around", "jump", "turn-around", "jump")
    assert result.captions[0].startswith("a person hops forward with both feet")


def test_captions_are_deterministic_and_prefixes():
    for source, name, description, sentences in ALL_CLIPS[::7]:
        ten = extra_captions(source, name, description, sentences, n=10, seed=2)
        assert extra_captions(source, name, description, sentences, n=10, seed=2) == ten
        assert extra_captions(source, name, description, sentences, n=3, seed=2).captions == ten.captions[:3]
    assert extra_captions("accad", "Male1_B3_Walk", seed=0) != extra_captions("accad", "Male1_B3_Walk", seed=1)


@pytest.mark.parametrize("name", [n for n in ACCAD_NAMES if "Left" in n or "Right" in n])
def test_mirrored_captions_swap_sides(name):
    result = extra_captions("accad", name, n=12)
    side = "left" if "Left" in name else "right"
    other = "right" if side == "left" else "left"
    mirrored = mirror_extra(result)
    assert mirrored.actions == tuple(mirror_label(a) for a in result.actions)
    assert any(other in a for a in mirrored.actions)
    for caption, flipped in zip(result.captions, mirrored.captions):
        assert _WORD[side].search(caption) and not _WORD[other].search(caption), caption
        assert _WORD[other].search(flipped) and not _WORD[side].search(flipped), flipped
        assert mirror_caption(flipped) == caption
    assert mirror_extra(mirrored) == result


def test_captions_of_sideless_clips_do_not_change_when_mirrored():
    for source, name, description, sentences in ALL_CLIPS:
        if "Left" in name or "Right" in name:
            continue
        result = extra_captions(source, name, description, sentences)
        assert mirror_extra(result) == result, name


@pytest.mark.parametrize("action", sorted(EXTRA_ACTIONS))
def test_new_actions_are_contents_with_several_phrasings(action):
    assert action in KNOWN_CONTENTS and action not in BANDAI_CONTENTS
    assert len(set(content_phrases(action))) >= 5
    assert len(captions_for(action, "normal")) == 8


@pytest.mark.parametrize("source,name,description", [
    ("accad", "Male1_C04_Moonwalk", None),
    ("accad", "Walk", None),
    ("accad", "Male1_C04", None),
    ("accad", "Male1_C04_run_to_walk", None),
    ("deepmimic", "humanoid3d_moonwalk", None),
    ("deepmimic", "humanoid3d_character", None),
    ("cmu", "walk", "walk"),
    ("cmu", "04_01", "juggle"),
    ("cmu", "04_01", "beach - walk"),
    ("cmu", "04_01", None),
    ("mixamo", "Walk", None),
    ("accad", "", None),
])
def test_unknown_names_raise_caption_error_naming_them(source, name, description):
    with pytest.raises(CaptionError) as info:
        extra_captions(source, name, description)
    message = str(info.value)
    assert (name and name in message) or source in message
    if description and description != "walk":
        assert description.split(" - ")[0] in message


def test_bad_n():
    assert extra_captions("accad", "Male1_B3_Walk", n=0).captions == ()
    with pytest.raises(ValueError):
        extra_captions("accad", "Male1_B3_Walk", n=-1)
    with pytest.raises(ValueError):
        extra_captions("deepmimic", "humanoid3d_kick", n=10_000)


def test_a_sequence_label_is_mirrored_action_by_action():
    from core.data.captions import mirror_label

    assert mirror_label("run-turn-left+walk") == "run-turn-right+walk"
    assert mirror_label("crouch+lie-down") == "crouch+lie-down"
    with pytest.raises(CaptionError):
        mirror_label("crouch+flies-away")
