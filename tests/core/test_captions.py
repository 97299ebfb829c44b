"""Tests for ``core.data.captions``: caption tables, generation, mirroring."""

from __future__ import annotations

import re

import pytest

from core.data.captions import (
    BANDAI_CONTENTS,
    EXTRA_ACTIONS,
    KNOWN_CONTENTS,
    KNOWN_STYLES,
    captions_for,
    content_phrases,
    mirror_caption,
    mirror_label,
    style_adverbs,
    style_phrases,
    style_states,
    style_subjects,
)
from core.errors import CaptionError, DatasetError

DATASET_1_CONTENTS = {
    "walk", "run", "dash", "walk-back", "walk-left", "walk-right", "bow",
    "bye", "guide", "byebye", "respond", "call", "punch", "kick", "slash",
    "dance-long", "dance-short",
}
DATASET_1_STYLES = {
    "normal", "happy", "sad", "angry", "proud", "not-confident",
    "masculinity", "feminine", "childish", "old", "tired", "active",
    "musical", "giant", "chimpira",
}
DATASET_2_CONTENTS = {
    "walk", "walk-turn-left", "walk-turn-right", "run", "wave-both-hands",
    "wave-left-hand", "wave-right-hand", "raise-up-both-hands",
    "raise-up-left-hand", "raise-up-right-hand",
}
DATASET_2_STYLES = {
    "active", "elderly", "exhausted", "feminine", "masculine", "normal",
    "youthful",
}

SIDE_CONTENTS = sorted(c for c in KNOWN_CONTENTS if "left" in c or "right" in c)
ALL_PAIRS = [(c, s) for c in sorted(KNOWN_CONTENTS) for s in sorted(KNOWN_STYLES)]

_WORD = {"left": re.compile(r"\bleft\b"), "right": re.compile(r"\bright\b")}


def _side(content: str) -> str:
    return "left" if "left" in content.split("-") else "right"


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


def _well_formed(text: str) -> bool:
    return (
        text == text.strip()
        and "  " not in text
        and text == text.lower()
        and text != ""
        and text[-1].isalnum()
    )


# --- tables ----------------------------------------------------------------

def test_known_labels_cover_both_corpora():
    assert BANDAI_CONTENTS == DATASET_1_CONTENTS | DATASET_2_CONTENTS
    assert KNOWN_CONTENTS == BANDAI_CONTENTS | EXTRA_ACTIONS
    assert not BANDAI_CONTENTS & EXTRA_ACTIONS
    assert KNOWN_STYLES == DATASET_1_STYLES | DATASET_2_STYLES
    assert isinstance(KNOWN_CONTENTS, frozenset)
    assert isinstance(KNOWN_STYLES, frozenset)


@pytest.mark.parametrize("content", sorted(KNOWN_CONTENTS))
def test_every_content_has_five_distinct_phrasings(content):
    phrases = content_phrases(content)
    assert isinstance(phrases, tuple)
    assert len(set(phrases)) >= 5
    assert all(_well_formed(p) for p in phrases)


@pytest.mark.parametrize("style", sorted(KNOWN_STYLES))
def test_every_style_has_five_distinct_phrasings(style):
    phrases = style_phrases(style)
    assert isinstance(phrases, tuple)
    assert len(set(phrases)) >= 5
    assert len(set(style_subjects(style))) >= 5
    assert phrases == style_subjects(style) + style_adverbs(style) + style_states(style)
    assert all(_well_formed(p) for p in phrases)
    if style != "normal":
        assert len(set(style_adverbs(style))) >= 5


@pytest.mark.parametrize("style", sorted(KNOWN_STYLES - {"normal"}))
def test_every_style_has_the_words_people_use(style):
    # Issue 22: kinds of people, manners and everyday adjectives, many of each.
    assert len(set(style_subjects(style))) >= 15
    assert len(set(style_adverbs(style))) >= 15
    assert len(set(style_states(style))) >= 5
    captions = captions_for("walk", style, n=200, seed=1)
    assert any(any(s in c for s in style_states(style)) and ("looking" in c or "who is" in c or ". " in c)
               for c in captions)


def test_takes_of_one_label_pair_get_different_captions():
    first, second = captions_for("walk", "tired", seed=1), captions_for("walk", "tired", seed=2)
    assert len(set(first) | set(second)) > 12


def test_normal_style_is_plain_subjects_without_adverbs():
    assert style_adverbs("normal") == ()
    assert style_states("normal") == ()
    assert {"a person", "someone", "a man", "a woman"} <= set(style_subjects("normal"))


@pytest.mark.parametrize("style", sorted(KNOWN_STYLES))
def test_subject_articles_agree(style):
    for subject in style_subjects(style):
        first, _, rest = subject.partition(" ")
        if first == "a":
            assert rest[0] not in "aeiou", subject
        elif first == "an":
            assert rest[0] in "aeiou", subject


@pytest.mark.parametrize("pair", [
    ("masculinity", "masculine"), ("old", "elderly"),
])
def test_synonym_styles_share_phrasings(pair):
    a, b = pair
    assert set(style_phrases(a)) & set(style_phrases(b))


@pytest.mark.parametrize("content", SIDE_CONTENTS)
def test_side_contents_name_their_side_only(content):
    side = _side(content)
    for phrase in content_phrases(content):
        assert _WORD[side].search(phrase), phrase
        assert not _WORD[_other(side)].search(phrase), phrase


def test_no_other_phrase_mentions_a_side():
    phrases = [p for c in KNOWN_CONTENTS - set(SIDE_CONTENTS) for p in content_phrases(c)]
    phrases += [p for s in KNOWN_STYLES for p in style_phrases(s)]
    for phrase in phrases:
        assert mirror_caption(phrase) == phrase, phrase


def test_side_phrasings_describe_the_motion():
    assert "waves the left hand" in content_phrases("wave-left-hand")
    assert "raises the right arm" in content_phrases("raise-up-right-hand")
    assert all("turn" in p for p in content_phrases("walk-turn-left"))
    assert any("side" in p for p in content_phrases("walk-right"))


# --- captions_for ----------------------------------------------------------

@pytest.mark.parametrize("content,style", ALL_PAIRS)
def test_captions_are_distinct_and_well_formed(content, style):
    captions = captions_for(content, style)
    assert len(captions) == 8
    assert len(set(captions)) == 8
    assert all(isinstance(c, str) and _well_formed(c) for c in captions)


def test_captions_are_deterministic():
    for content, style in [("walk", "old"), ("wave-left-hand", "active"), ("bow", "normal")]:
        first = captions_for(content, style, n=10, seed=3)
        assert captions_for(content, style, n=10, seed=3) == first
        assert captions_for(content, style, n=4, seed=3) == first[:4]
    assert captions_for("walk", "old", seed=0) != captions_for("walk", "old", seed=1)


def test_captions_use_content_and_style_phrasings():
    vps = content_phrases("walk-turn-left")
    subjects = style_subjects("elderly")
    adverbs = style_adverbs("elderly")
    captions = captions_for("walk-turn-left", "elderly", n=20)
    for caption in captions:
        assert any(all(w in caption for w in vp.split()) for vp in vps), caption
    assert any(caption.startswith(subjects) for caption in captions)
    assert any(any(a in caption for a in adverbs) for caption in captions)


def test_normal_captions_have_no_adverb():
    subjects = style_subjects("normal")
    vps = content_phrases("walk")
    allowed = {f"{s} {vp}" for s in subjects for vp in vps}
    assert set(captions_for("walk", "normal", n=20)) <= allowed


def test_label_case_and_whitespace_are_ignored():
    assert captions_for(" Walk ", "OLD") == captions_for("walk", "old")


@pytest.mark.parametrize("content", SIDE_CONTENTS)
@pytest.mark.parametrize("style", sorted(KNOWN_STYLES))
def test_side_captions_name_their_side_only(content, style):
    side = _side(content)
    for caption in captions_for(content, style, n=12):
        assert _WORD[side].search(caption), caption
        assert not _WORD[_other(side)].search(caption), caption


def test_n_zero_and_bad_n():
    assert captions_for("walk", "happy", n=0) == []
    with pytest.raises(ValueError):
        captions_for("walk", "happy", n=-1)
    with pytest.raises(ValueError):
        captions_for("bow", "normal", n=10_000)


# --- errors ----------------------------------------------------------------

def test_unknown_content_raises_caption_error():
    with pytest.raises(CaptionError) as info:
        captions_for("moonwalk", "normal")
    message = str(info.value)
    assert "moonwalk" in message
    assert "walk-turn-left" in message and "dance-short" in message
    assert isinstance(info.value, DatasetError)


def test_unknown_style_raises_caption_error():
    with pytest.raises(CaptionError) as info:
        captions_for("walk", "sleepy")
    message = str(info.value)
    assert "sleepy" in message
    assert "chimpira" in message and "youthful" in message


@pytest.mark.parametrize("call", [
    lambda: content_phrases("moonwalk"),
    lambda: style_phrases("bored"),
    lambda: style_subjects("bored"),
    lambda: style_adverbs("bored"),
    lambda: mirror_label("moonwalk"),
])
def test_lookups_reject_unknown_labels(call):
    with pytest.raises(CaptionError):
        call()


# --- mirroring -------------------------------------------------------------

@pytest.mark.parametrize("text,expected", [
    ("waves the left hand", "waves the right hand"),
    ("raises the right arm", "raises the left arm"),
    ("Left foot forward, RIGHT hand up", "Right foot forward, LEFT hand up"),
    ("a left-hand wave", "a right-hand wave"),
    ("a lefthand wave", "a righthand wave"),
    ("right-handed and drifting leftwards", "left-handed and drifting rightwards"),
    ("a bright leftover, rightly", "a bright leftover, rightly"),
    ("no side at all", "no side at all"),
])
def test_mirror_caption_swaps_whole_words(text, expected):
    assert mirror_caption(text) == expected
    assert mirror_caption(expected) == text


@pytest.mark.parametrize(
    "content,style", [(c, s) for c in SIDE_CONTENTS for s in ("normal", "old")]
)
def test_mirror_caption_is_an_involution(content, style):
    for caption in captions_for(content, style, n=12):
        mirrored = mirror_caption(caption)
        assert mirrored != caption
        assert mirror_caption(mirrored) == caption


@pytest.mark.parametrize("content,expected", [
    ("wave-left-hand", "wave-right-hand"),
    ("wave-right-hand", "wave-left-hand"),
    ("raise-up-left-hand", "raise-up-right-hand"),
    ("walk-turn-left", "walk-turn-right"),
    ("walk-turn-right", "walk-turn-left"),
    ("walk-left", "walk-right"),
    ("walk-right", "walk-left"),
    ("walk", "walk"),
    ("wave-both-hands", "wave-both-hands"),
    ("byebye", "byebye"),
])
def test_mirror_label(content, expected):
    assert mirror_label(content) == expected


@pytest.mark.parametrize("content", sorted(KNOWN_CONTENTS))
def test_mirror_label_is_an_involution(content):
    assert mirror_label(mirror_label(content)) == content
    assert mirror_label(content) in KNOWN_CONTENTS


@pytest.mark.parametrize("content", sorted(KNOWN_CONTENTS))
def test_mirrored_phrasings_are_the_mirrored_labels_phrasings(content):
    mirrored = {mirror_caption(p) for p in content_phrases(content)}
    assert mirrored == set(content_phrases(mirror_label(content)))


def test_mirrored_wave_left_captions_match_the_right_hand():
    right_vps = content_phrases("wave-right-hand")
    for caption in captions_for("wave-left-hand", "active", n=16):
        mirrored = mirror_caption(caption)
        assert _WORD["right"].search(mirrored) and not _WORD["left"].search(mirrored)
        # A progressive phrasing may hold a one-word adverb after "is" ("the
        # person is actively waving the right hand"), as the grammar allows.
        assert any(
            vp in mirrored
            or (vp.startswith("is ") and re.search(rf"\bis \w+ {re.escape(vp[3:])}", mirrored))
            for vp in right_vps
        ), mirrored
