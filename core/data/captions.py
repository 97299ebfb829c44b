"""Synthetic English captions for the Bandai Namco corpus and the extra sources.

The two Bandai-Namco-Research-Motiondataset corpora carry no free text, only
two labels per clip: a *content* (what the body does: ``walk``, ``bow``,
``wave-left-hand``...) and a *style* (how it does it: ``happy``, ``old``,
``chimpira``...).  A text-to-motion model needs sentences, so this module
turns a ``(content, style)`` pair into a handful of short, varied captions.

Caption grammar
---------------
Every caption is lower case, single spaced, without a final period, and
mostly one clause::

    caption  := SUBJECT VP
              | SUBJECT VP ADVERBIAL
              | SUBJECT ADVERB VP          (single-word adverb before the verb)
              | SUBJECT "is" ADVERB VERB-ing ...   (same, for progressive VPs)
              | ADVERB "," SUBJECT VP      (single-word adverb in front)
              | SUBJECT VP ", looking" STATE
              | SUBJECT "who is" STATE VP
              | SUBJECT VP ". they look" STATE | SUBJECT VP ". the person seems" STATE

* ``VP`` is a third-person singular verb phrase taken from the content
  table (:func:`content_phrases`): ``"walks forward"``, ``"is walking
  forward"``, ``"waves the left hand"``.
* ``SUBJECT`` is a singular noun phrase.  It is either a *styled subject*
  taken from the style table (``"an elderly person"``, ``"a street thug"``)
  or a *plain subject* (``"a person"``, ``"someone"``) when the style is
  carried by the adverbial instead.
* ``ADVERBIAL`` is an adverb or adverbial phrase from the style table
  (``"energetically"``, ``"with a lot of energy"``, ``"like a giant"``).
  Phrases of several words always go after the verb phrase; a single-word
  adverb goes either after the verb phrase or just before the verb (after
  ``"is"`` in a progressive), and always before it when the verb phrase
  already ends in an ``-ly`` adverb (``"someone sadly bows deeply"``).

:func:`captions_for` mixes four forms: styled subject alone (``"a proud
man bows"``), plain subject plus adverbial (``"someone waves both hands
energetically"``), less often both (``"an old man slowly walks
forward"``), and a plain subject with a *state*, what the person is or looks
(``"a person walks forward, looking worn out"``, ``"someone who is frail
bows"``).  Each style's subjects name kinds of people who move that way
(``"a grandmother"``, ``"a toddler"``, ``"a soldier"``), its adverbials the
manner (``"with heavy dragging steps"``, ``"swinging her hips"``) as well as
the adverbs, and its states the everyday adjectives (``"drained"``,
``"peppy"``), so that a prompt in other words than the label's lands near a
caption of its style.  The ``normal`` style has plain subjects only (``"a person"``,
``"a man"``, ``"a woman"``...) and no adverbials.

Sides
-----
Only contents whose label names a side (``walk-left``, ``walk-turn-right``,
``wave-left-hand``, ``raise-up-right-hand``...) mention a side, and every
phrasing of such a content names that side and never the other one.  The
right-hand tables are built by mirroring the left-hand ones, so a mirrored
caption (:func:`mirror_caption`) is always a valid caption of the mirrored
clip's label (:func:`mirror_label`).  No other phrase in the tables contains
the words "left" or "right", so mirroring leaves the captions of the other
contents unchanged.

Extra sources (ACCAD, CMU, DeepMimic)
-------------------------------------
The clips of ``extra-motion.tar.xz`` have no style label, only what the body
does, and :func:`extra_captions` reads that from each source's own text:

* **ACCAD** file names (``Male1_C04_RunToHopToWalk``): the action part is
  split at its capitals, numbers and take marks dropped (``Walk1``,
  ``TurnLeft90``, ``SwayT2``, ``S2_``, ``_Take_001``), ``To`` (or ``2``
  between words: ``Run2Hop2Walk``) separates actions, and word groups map
  to actions (``WalkTurnLeft`` -> ``walk-turn-left``, ``SideStepLeft`` ->
  ``walk-left``, ``WalkWithBox`` -> ``carry``, ``Stop`` -> ``stand``).  The
  subject names the performer: "a man", "a guy" for Male1, "a woman", "a
  lady" for Female1, or "a person", "someone".
* **DeepMimic** clip stems (``humanoid3d_cartwheel``) map one to one.
* **CMU** trials: each KIT-ML sentence is a caption (cleaned to the
  convention above), then the index text made a sentence ("playground -
  climb, sit" -> "a person on a playground climbs, then sits"), then
  phrasings of the actions its clauses name.  A trial without an index text
  takes its actions from the verbs of its sentences.

The actions are contents of the table above (:data:`EXTRA_ACTIONS`, 10-12
phrasings each; Bandai labels are reused where the motion is the same), and
the subjects carry no style words: these sources have no style.

A take that holds several actions (``RunToHopToWalk``) is captioned as the
sequence, "a person runs, then hops, then walks", and not cut into one clip
per action: the name says which actions follow each other but not where one
ends and the next begins, and a cut at a guessed frame would label part of
a run as a hop.  The motion itself is whole and real, so a caption that reads
it in order is true of every frame range the data build takes from it.
Side words work as for the Bandai contents (:func:`mirror_extra`).

Everything here is deterministic and pure Python: the same ``(content,
style, n, seed)`` gives the same captions on every machine and Python
version (the random generator is seeded from a CRC-32 of the arguments, not
from :func:`hash`, which is salted per process).
"""

from __future__ import annotations

import functools
import random
import re
import zlib
from dataclasses import dataclass

from core.errors import CaptionError

__all__ = [
    "BANDAI_CONTENTS",
    "EXTRA_ACTIONS",
    "ExtraCaption",
    "KNOWN_CONTENTS",
    "KNOWN_STYLES",
    "STYLE_ALIASES",
    "canonical_style",
    "captions_for",
    "content_phrases",
    "extra_captions",
    "mirror_caption",
    "mirror_extra",
    "mirror_label",
    "sideless_turn_captions",
    "style_adverbs",
    "style_phrases",
    "style_states",
    "style_subjects",
]


# ---------------------------------------------------------------------------
# Left/right mirroring
# ---------------------------------------------------------------------------

# "left" / "right" as a whole word, optionally glued to a few suffixes
# ("lefthand", "righthanded", "leftward", "rightwards").  Hyphenated forms
# such as "left-hand" match through the word boundary at the hyphen.
_SIDE_WORD = re.compile(r"\b(left|right)(hand(?:ed|s)?|wards?)?\b", re.IGNORECASE)
_OPPOSITE = {"left": "right", "right": "left"}


def _swap_side(match: re.Match[str]) -> str:
    word = match.group(1)
    suffix = match.group(2) or ""
    swapped = _OPPOSITE[word.lower()]
    if word.isupper() and (not suffix or suffix.isupper()):
        swapped = swapped.upper()
    elif word[0].isupper():
        swapped = swapped.capitalize()
    return swapped + suffix


def mirror_caption(text: str) -> str:
    """Return *text* with the words "left" and "right" swapped.

    Whole words only ("left", "Right", "LEFT"), including the hyphenated and
    glued forms "left-hand", "lefthand", "left-handed", "leftward(s)".
    Words that merely contain the letters ("leftover", "rightly",
    "bright") are untouched.  An all-capital word stays all capital and a
    capitalised word stays capitalised; otherwise the result is lower case.
    Applying the function twice gives back the original text (for words
    written in one of those three cases).

    The swap is purely lexical: "all right" or "has left" would be swapped
    too.  The caption tables below never use those senses.
    """
    return _SIDE_WORD.sub(_swap_side, text)


# ---------------------------------------------------------------------------
# Content table: third-person singular verb phrases
# ---------------------------------------------------------------------------

def _mirrored(phrases: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(mirror_caption(p) for p in phrases)


_WALK_LEFT = (
    "sidesteps to the left",
    "steps sideways to the left",
    "walks sideways to the left",
    "moves to the left with side steps",
    "shuffles sideways to the left",
    "takes a few side steps to the left",
    "steps out to the left side",
    "moves sideways toward the left",
    "is stepping sideways to the left",
    "shifts over to the left with sideways steps",
    "steps the left foot out to the side and brings the other foot after it",
)

_WALK_TURN_LEFT = (
    "walks forward and turns left",
    "walks and turns to the left",
    "walks ahead and then turns left",
    "makes a left turn while walking",
    "turns left while walking",
    "walks forward and takes a left turn",
    "strides forward and turns left",
    "walks along and turns toward the left",
    "turns to the left partway through a walk",
    "is walking and turning to the left",
    "heads forward and then turns left",
    "changes course with a left turn while walking",
    "walks in a circle, turning left",
    "walks round in a circle, turning left",
    "keeps turning left, walking in a curve",
)

_WAVE_LEFT_HAND = (
    "waves the left hand",
    "waves with the left hand",
    "waves hello with the left hand",
    "raises the left hand and waves it",
    "gives a wave with the left hand",
    "waves the left arm in greeting",
    "waves hi with the left hand",
    "is waving the left hand",
    "greets someone with a wave of the left hand",
    "moves the raised left hand from side to side",
    "waves the left hand back and forth",
)

_RAISE_UP_LEFT_HAND = (
    "raises the left hand",
    "raises the left arm",
    "lifts the left hand up",
    "puts the left hand up",
    "raises the left arm overhead",
    "holds the left hand up high",
    "lifts the left arm up",
    "puts the left hand in the air",
    "is raising the left hand",
    "stretches the left arm up above the head",
    "holds up the left hand",
)

_CONTENT_PHRASES: dict[str, tuple[str, ...]] = {
    # --- locomotion (both corpora) -------------------------------------
    "walk": (
        "walks forward",
        "walks straight ahead",
        "is walking forward",
        "takes a few steps forward",
        "strolls forward",
        "walks ahead",
        "strides forward",
        "paces forward",
        "heads forward on foot",
        "puts one foot in front of the other",
        "is walking straight ahead",
        "walks along",
    ),
    "run": (
        "runs forward",
        "runs straight ahead",
        "is running forward",
        "jogs forward",
        "runs ahead",
        "breaks into a run",
        "runs along",
        "is running straight ahead",
        "takes off running",
        "goes for a run",
        "moves forward at a run",
    ),
    "dash": (
        "dashes forward",
        "sprints forward",
        "runs forward at full speed",
        "sprints straight ahead",
        "breaks into a sprint",
        "is dashing forward",
        "races forward",
        "bolts ahead",
        "is sprinting forward",
        "makes a dash forward",
        "charges forward at a sprint",
    ),
    "walk-back": (
        "walks backward",
        "walks backwards",
        "steps backward",
        "takes a few steps back",
        "backs away",
        "moves backward step by step",
        "backs up",
        "retreats a few steps",
        "is walking backward",
        "steps back one foot at a time",
        "walks in reverse",
    ),
    "walk-left": _WALK_LEFT,
    "walk-right": _mirrored(_WALK_LEFT),
    "walk-turn-left": _WALK_TURN_LEFT,
    "walk-turn-right": _mirrored(_WALK_TURN_LEFT),
    # --- greetings and gestures (dataset 1) -----------------------------
    "bow": (
        "bows",
        "bows politely",
        "takes a bow",
        "bows deeply",
        "bends forward in a bow",
        "gives a polite bow",
        "makes a bow",
        "is bowing",
        "bends at the waist in a bow",
        "lowers the head and upper body in a bow",
        "bows to someone",
    ),
    # One raised hand waving goodbye.
    "bye": (
        "waves goodbye",
        "waves goodbye with one hand",
        "waves a hand to say goodbye",
        "says goodbye with a wave of the hand",
        "waves farewell",
        "raises a hand and waves goodbye",
        "waves bye",
        "is waving goodbye",
        "waves goodbye to someone",
        "lifts one hand and waves it to say bye",
        "gives a goodbye wave",
    ),
    # Both hands raised by the head, waving: a big "bye-bye".
    "byebye": (
        "waves goodbye with both hands",
        "waves both hands to say goodbye",
        "says bye-bye with both hands",
        "waves farewell with both hands",
        "raises both hands and waves goodbye",
        "gives a big two-handed goodbye wave",
        "waves bye-bye with both hands",
        "is waving goodbye with both hands",
        "waves both arms overhead to say goodbye",
        "lifts both hands by the head and waves bye",
        "waves both hands from side to side in farewell",
    ),
    # An arm held out to one side, showing someone the way.
    "guide": (
        "gestures with an arm to show the way",
        "points the way with an open hand",
        "shows the way with a sweep of the arm",
        "holds out a hand to direct a visitor",
        "guides a guest with a hand gesture",
        "motions with a hand to lead the way",
        "shows someone the way",
        "is showing someone the way",
        "directs someone with an outstretched arm",
        "holds an arm out to one side to show the way",
        "ushers a guest along with an open hand",
    ),
    # One hand raised high overhead, as when answering a roll call.
    "respond": (
        "raises a hand to respond",
        "raises a hand in reply",
        "puts a hand up to answer",
        "responds by raising a hand",
        "raises one hand high to answer",
        "lifts a hand up high in response",
        "shoots a hand up to answer",
        "is raising a hand to answer",
        "answers a roll call by raising a hand",
        "lifts one arm straight up to answer",
        "sticks a hand up in response",
    ),
    # Both hands beckoning someone to come over.
    "call": (
        "beckons another person to come over",
        "calls a friend over with a hand gesture",
        "waves a friend over",
        "gestures for another person to come closer",
        "beckons with both hands",
        "motions a friend to come here",
        "beckons someone over",
        "waves someone over with both hands",
        "is beckoning another person over",
        "signals for someone to come closer",
        "pulls both hands in toward the body to call someone over",
    ),
    # --- fighting (dataset 1, normal style only) ------------------------
    "punch": (
        "throws a punch",
        "throws punches",
        "punches forward",
        "throws a series of punches",
        "strikes with the fists",
        "punches from a fighting stance",
        "hurls a punch",
        "throws a jab",
        "is throwing punches",
        "jabs with the fists",
        "shoots a fist forward",
    ),
    "kick": (
        "kicks",
        "throws a kick",
        "kicks forward",
        "delivers a kick",
        "performs a few kicks",
        "kicks from a fighting stance",
        "kicks out with one leg",
        "is kicking",
        "lashes out with a foot",
        "swings a leg up in a kick",
        "thrusts a foot forward",
    ),
    # Both hands together on an imaginary sword swung from overhead.
    "slash": (
        "slashes with a sword",
        "swings a sword held in both hands",
        "makes a two-handed sword slash",
        "swings a blade down from overhead",
        "cuts with a sword",
        "performs sword slashes",
        "is slashing with a sword",
        "chops down with a sword",
        "brings a sword down with both hands",
        "swings both hands down as if holding a sword",
        "strikes down with a blade",
    ),
    # --- dance (dataset 1, normal style only) ---------------------------
    "dance-long": (
        "dances",
        "performs a long dance",
        "does a long dance routine",
        "dances for a long time",
        "performs an extended dance routine",
        "dances through a full routine",
        "dances a long routine",
        "is dancing through a long routine",
        "keeps dancing for a long while",
        "performs a lengthy dance",
        "goes through a long series of dance moves",
    ),
    "dance-short": (
        "dances briefly",
        "performs a short dance",
        "does a short dance routine",
        "dances for a moment",
        "performs a quick dance",
        "breaks into a short dance",
        "does a brief dance",
        "is doing a short dance",
        "does a little dance",
        "busts out a short dance move",
        "performs a brief dance routine",
    ),
    # --- hand gestures (dataset 2) --------------------------------------
    "wave-both-hands": (
        "waves both hands",
        "waves with both hands",
        "waves both arms",
        "waves hello with both hands",
        "raises both hands and waves them",
        "gives a big wave with both hands",
        "is waving both hands",
        "waves hi with both hands",
        "waves both arms in the air",
        "lifts both hands and moves them from side to side",
        "greets someone with a two-handed wave",
    ),
    "wave-left-hand": _WAVE_LEFT_HAND,
    "wave-right-hand": _mirrored(_WAVE_LEFT_HAND),
    "raise-up-both-hands": (
        "raises both hands",
        "raises both arms",
        "lifts both hands up",
        "puts both hands up",
        "raises both arms overhead",
        "throws both hands up in the air",
        "lifts both arms up",
        "puts both hands in the air",
        "is raising both hands",
        "stretches both arms up above the head",
        "holds both hands up high",
    ),
    "raise-up-left-hand": _RAISE_UP_LEFT_HAND,
    "raise-up-right-hand": _mirrored(_RAISE_UP_LEFT_HAND),
}


# ---------------------------------------------------------------------------
# Actions of the extra sources (ACCAD, CMU, DeepMimic)
# ---------------------------------------------------------------------------
# The extra clips carry no style, only what the body does; each action their
# names and descriptions hold is a content of its own here (see
# extra_captions below).  Where an action is one the Bandai corpora already
# have (walk, run, walk-back, the sidesteps walk-left/-right, the walking
# turns, punch, kick) the Bandai label is reused, so both sources share it.

_RUN_TURN_LEFT = (
    "runs and turns left",
    "runs forward and turns to the left",
    "makes a left turn while running",
    "turns left while running",
    "runs ahead and then turns left",
    "takes a left turn at a run",
    "is running and turning left",
    "turns to the left mid-run",
    "runs along and turns toward the left",
    "curves off to the left while running",
    "heads forward at a run and turns left",
)

_TURN_LEFT = (
    "turns left",
    "turns to the left",
    "makes a left turn",
    "turns around to the left",
    "swivels to the left",
    "turns the body to the left",
    "turns toward the left",
    "is turning to the left",
    "pivots to the left",
    "rotates to face the left",
    "turns on the spot to the left",
)

_ACTION_PHRASES: dict[str, tuple[str, ...]] = {
    # --- standing, idling ------------------------------------------------
    "stand": (
        "stands still",
        "stands in place",
        "stands upright",
        "is standing still",
        "stands without moving much",
        "comes to a standstill",
        "stays still",
        "holds still",
        "remains standing",
        "is standing in place",
        "stands with the arms at the sides",
    ),
    "idle": (
        "waits in place",
        "stands and waits",
        "idles on the spot",
        "is waiting around",
        "shifts weight while waiting",
        "stands around idly",
        "waits around",
        "is waiting in place",
        "stands by and waits",
        "loiters on the spot",
        "passes the time standing around",
    ),
    "sway": (
        "sways from side to side",
        "sways gently in place",
        "rocks the body from side to side",
        "is swaying on the spot",
        "sways back and forth",
        "shifts the weight from foot to foot",
        "rocks from side to side",
        "sways the body to and fro",
        "is swaying from side to side",
        "leans from one side to the other",
        "sways in place",
    ),
    "swing-arms": (
        "swings the arms",
        "swings both arms back and forth",
        "lets the arms swing",
        "is swinging the arms",
        "swings the arms loosely",
        "swings the arms around",
        "swings both arms",
        "is swinging both arms back and forth",
        "moves the arms back and forth",
        "swings the arms at the sides",
        "lets the arms hang and swing",
    ),
    "look-around": (
        "looks around",
        "looks around in every direction",
        "turns the head to look around",
        "is looking around",
        "glances around",
        "looks about curiously",
        "looks about",
        "gazes around",
        "surveys the surroundings",
        "turns the head from side to side",
        "scans the area",
        "is glancing around",
    ),
    "gesture": (
        "gestures while talking",
        "talks with the hands",
        "makes conversational hand gestures",
        "gestures as if in a conversation",
        "is gesturing while speaking",
        "moves the hands while chatting",
        "uses the hands while talking",
        "gestures during a conversation",
        "is talking with the hands",
        "makes hand gestures while explaining something",
        "chats and gestures",
    ),
    "random-moves": (
        "moves around",
        "does a mix of movements",
        "moves about in various ways",
        "performs a variety of movements",
        "is moving around",
        "does a few different movements",
        "moves about",
        "does random movements",
        "makes all sorts of movements",
        "is doing various movements",
        "goes through an assortment of movements",
    ),
    # --- locomotion --------------------------------------------------------
    "jog": (
        "jogs forward",
        "jogs along",
        "is jogging forward",
        "jogs at an easy pace",
        "goes for a jog",
        "jogs straight ahead",
        "jogs",
        "trots forward",
        "is jogging along",
        "jogs ahead",
        "moves forward at a jog",
    ),
    "run-back": (
        "runs backward",
        "runs backwards",
        "is running backward",
        "jogs backward",
        "runs in reverse",
        "backpedals quickly",
        "is running backwards",
        "backpedals",
        "runs back without turning around",
        "retreats at a run",
        "moves backward at a run",
    ),
    "run-turn-left": _RUN_TURN_LEFT,
    "run-turn-right": _mirrored(_RUN_TURN_LEFT),
    "turn-left": _TURN_LEFT,
    "turn-right": _mirrored(_TURN_LEFT),
    "turn-around": (
        "turns around",
        "turns all the way around",
        "turns to face the other way",
        "spins around to face back",
        "is turning around",
        "does an about-face",
        "turns to face the opposite direction",
        "pivots around",
        "turns around on the spot",
        "does a u-turn",
        "turns and faces backward",
    ),
    "change-direction": (
        "changes direction",
        "turns to change direction",
        "switches direction",
        "heads off in a new direction",
        "is changing direction",
        "turns and goes another way",
        "changes course",
        "veers off in another direction",
        "switches to a new direction",
        "is changing course",
        "shifts to a different direction",
    ),
    "skip": (
        "skips forward",
        "skips along",
        "is skipping forward",
        "moves along with a skip",
        "skips ahead",
        "moves forward with skipping steps",
        "is skipping along",
        "goes skipping ahead",
        "hops from foot to foot while moving forward",
        "does a few skips",
    ),
    "hop": (
        "hops",
        "hops forward",
        "hops on one foot",
        "takes a hop",
        "is hopping",
        "makes a little hop",
        "hops in place",
        "is hopping forward",
        "bounces on one foot",
        "does a small hop",
        "springs off one foot",
    ),
    "leap": (
        "leaps",
        "leaps forward",
        "takes a big leap",
        "leaps over something",
        "is leaping forward",
        "makes a long leap",
        "bounds forward",
        "springs forward",
        "is leaping",
        "takes a running leap",
        "makes a long jump forward",
    ),
    "jump": (
        "jumps",
        "jumps forward",
        "jumps up",
        "takes a jump",
        "is jumping",
        "jumps with both feet",
        "jumps in place",
        "is jumping up",
        "does a jump",
        "springs up off both feet",
    ),
    "sneak": (
        "sneaks forward",
        "walks stealthily",
        "creeps forward quietly",
        "tiptoes ahead",
        "is sneaking forward",
        "sneaks along",
        "creeps along",
        "tiptoes forward",
        "is creeping forward",
        "prowls forward",
        "walks on tiptoe",
    ),
    "zombie-walk": (
        "walks like a zombie",
        "shambles forward like a zombie",
        "lurches forward like a zombie",
        "staggers ahead like the undead",
        "is walking like a zombie",
        "shuffles along like a zombie",
        "shambles along like a zombie",
        "is shambling forward like a zombie",
        "stumbles forward like a zombie",
        "drags the feet along like a zombie",
        "walks with both arms held out like a zombie",
    ),
    # --- ground --------------------------------------------------------------
    "crouch": (
        "crouches",
        "crouches down",
        "squats down",
        "is crouching",
        "bends the knees into a crouch",
        "ducks down into a crouch",
        "squats",
        "is squatting down",
        "gets down into a crouch",
        "lowers the body by bending the knees",
    ),
    "lie-down": (
        "lies down",
        "lies down on the ground",
        "lies flat on the floor",
        "gets down and lies on the floor",
        "is lying on the ground",
        "stretches out on the floor",
        "lies down flat",
        "is lying down",
        "reclines on the floor",
        "lays down on the floor",
        "lowers the body down to lie on the ground",
    ),
    "get-up-face-down": (
        "gets up from lying face down",
        "gets up off the floor from lying on the stomach",
        "pushes up from the floor and stands",
        "rises from a face-down position",
        "stands up after lying face down",
        "is getting up from lying face down",
        "gets back up from lying face down",
        "gets to the feet from lying prone",
        "rises from lying on the stomach",
        "pushes the body up off the floor and gets up",
        "is rising from a face-down position",
    ),
    "get-up-face-up": (
        "gets up from lying on the back",
        "gets up off the floor from lying face up",
        "sits up from the floor and stands",
        "rises from a face-up position",
        "stands up after lying on the back",
        "is getting up from lying on the back",
        "gets back up from lying face up",
        "gets to the feet from lying supine",
        "rises from lying on the back",
        "sits up and gets to the feet",
        "is rising from a face-up position",
    ),
    "stand-up": (
        "stands up",
        "rises",
        "gets to the feet",
        "straightens up",
        "rises to a standing position",
        "is standing up",
        "gets up",
        "rises to the feet",
        "is getting up",
        "pushes up to a standing position",
    ),
    "crawl": (
        "crawls forward",
        "crawls on hands and knees",
        "crawls along the floor",
        "is crawling forward",
        "crawls ahead on all fours",
        "moves forward on all fours",
        "crawls across the floor",
        "is crawling on hands and knees",
        "creeps forward on all fours",
        "goes forward on hands and knees",
    ),
    "crawl-back": (
        "crawls backward",
        "crawls backwards",
        "crawls backward on hands and knees",
        "is crawling backward",
        "backs up on all fours",
        "moves backward on all fours",
        "crawls back",
        "is crawling backwards",
        "creeps backward on all fours",
        "moves back on hands and knees",
    ),
    "roll": (
        "rolls",
        "rolls on the ground",
        "does a forward roll",
        "tucks and rolls",
        "rolls over the floor",
        "is rolling on the ground",
        "rolls over",
        "does a roll",
        "somersaults",
        "curls up and rolls along the ground",
        "is rolling over",
    ),
    # --- acrobatics --------------------------------------------------------
    "cartwheel": (
        "does a cartwheel",
        "turns a cartwheel",
        "performs a cartwheel",
        "cartwheels",
        "is doing a cartwheel",
        "does a cartwheel across the floor",
        "is turning a cartwheel",
        "cartwheels across the floor",
        "does a sideways cartwheel",
        "goes over sideways on both hands",
        "puts both hands down and swings the legs over sideways",
    ),
    "backflip": (
        "does a backflip",
        "does a back flip",
        "flips backward",
        "performs a backflip",
        "is doing a backflip",
        "jumps into a backflip",
        "does a backward somersault",
        "is flipping backward",
        "somersaults backward",
        "jumps up and flips over backward",
    ),
    "sideflip": (
        "does a side flip",
        "does a sideflip",
        "flips sideways",
        "performs a side flip",
        "is doing a side flip",
        "jumps into a sideways flip",
        "does a sideways somersault",
        "is flipping sideways",
        "somersaults sideways",
        "jumps up and flips over sideways",
    ),
    "spin": (
        "spins",
        "spins around",
        "spins on the spot",
        "does a spin",
        "is spinning around",
        "twirls around",
        "twirls",
        "whirls around",
        "spins in place",
        "turns a full circle on the spot",
        "is twirling around",
    ),
    "spinkick": (
        "does a spinning kick",
        "does a spin kick",
        "spins and kicks",
        "performs a spinning kick",
        "is doing a spin kick",
        "kicks with a full spin",
        "spins around and kicks",
        "kicks while spinning around",
        "whirls around into a kick",
        "is spinning and kicking",
        "does a turning kick",
    ),
    # --- objects -------------------------------------------------------------
    "pick-up": (
        "picks up a box",
        "picks something up",
        "bends down and picks up a box",
        "lifts a box off the floor",
        "is picking something up",
        "picks an object up from the floor",
        "picks up an object",
        "is picking up a box",
        "reaches down and picks up a box",
        "grabs a box off the floor",
        "scoops something up from the ground",
    ),
    "put-down": (
        "puts down a box",
        "sets a box down",
        "puts something down",
        "bends down and puts a box on the floor",
        "is putting down a box",
        "places a box on the floor",
        "sets something down",
        "is setting a box down",
        "lowers a box to the floor",
        "bends over and sets a box on the ground",
        "places an object on the floor",
    ),
    "lift": (
        "lifts a box",
        "lifts a heavy box",
        "picks up a box and lifts it",
        "heaves a box up",
        "is lifting a box",
        "raises a box up",
        "hoists a box",
        "lifts a box up",
        "lifts a box with both hands",
        "is raising a box",
        "picks a box up and raises it",
    ),
    "carry": (
        "walks carrying a box",
        "carries a box",
        "walks with a box",
        "carries a box while walking",
        "is carrying a box",
        "walks along holding a box",
        "walks holding a box",
        "carries a box along",
        "is walking with a box",
        "walks with a box in both hands",
        "carries a box in the arms",
    ),
    "carry-run": (
        "runs carrying a box",
        "runs with a box",
        "carries a box while running",
        "is running with a box",
        "runs along holding a box",
        "hurries along with a box",
        "runs holding a box",
        "is running while carrying a box",
        "runs with a box in both hands",
        "carries a box at a run",
        "runs along with a box",
    ),
    # --- dance ---------------------------------------------------------------
    "dance": (
        "dances",
        "is dancing",
        "does a dance",
        "dances a few steps",
        "moves to a beat",
        "performs a dance",
        "dances around",
        "busts a move",
        "grooves to the music",
        "is dancing around",
        "does some dance moves",
    ),
    "dance-spin": (
        "dances and spins",
        "spins while dancing",
        "does a spinning dance move",
        "twirls in a dance",
        "is dancing and spinning",
        "dances with a pirouette",
        "twirls while dancing",
        "does a dance spin",
        "dances and twirls around",
        "spins around in a dance",
        "dances with a full spin",
    ),
    # --- fighting, tools -----------------------------------------------------
    "swordplay": (
        "swings a sword",
        "fights with a sword",
        "does swordplay",
        "fences with a sword",
        "is sword fighting",
        "practises sword moves",
        "wields a sword",
        "duels with a sword",
        "thrusts and parries with a sword",
        "is swinging a sword",
        "practices sword fighting",
    ),
    # --- playground, climbing (CMU subject 01) -------------------------------
    "climb": (
        "climbs",
        "climbs up",
        "climbs a ladder",
        "is climbing",
        "clambers up",
        "climbs up the bars",
        "climbs upward",
        "is climbing up",
        "climbs hand over hand",
        "makes the way up",
    ),
    "climb-down": (
        "climbs down",
        "descends",
        "climbs back down",
        "is climbing down",
        "clambers down",
        "makes the way down",
        "climbs downward",
        "climbs down a ladder",
        "is climbing back down",
        "clambers back down",
        "lowers the body down hand over hand",
    ),
    "hang": (
        "hangs from a bar",
        "hangs by the hands",
        "hangs from the bars",
        "is hanging from a bar",
        "dangles from a bar",
        "holds on and hangs",
        "hangs",
        "hangs on a bar",
        "is hanging by the hands",
        "dangles by the arms",
        "hangs from a bar with both hands",
    ),
    "swing": (
        "swings from a bar",
        "swings while hanging",
        "swings back and forth on a bar",
        "is swinging from a bar",
        "hangs and swings",
        "swings the body while hanging",
        "swings",
        "is swinging back and forth",
        "sways back and forth while hanging",
        "swings the legs while hanging from a bar",
    ),
    "crawl-under": (
        "goes under something",
        "crawls underneath",
        "ducks under a bar",
        "squeezes underneath",
        "is going under a bar",
        "passes under a bar",
        "crawls under a bar",
        "ducks underneath",
        "goes underneath a bar",
        "is crawling underneath",
        "slips under a bar",
    ),
    "sit": (
        "sits",
        "sits down",
        "sits and dangles the legs",
        "takes a seat",
        "is sitting",
        "sits with the legs dangling",
        "has a seat",
        "is sitting down",
        "sits on a ledge",
        "lowers the body into a seated position",
        "sits with the legs hanging down",
    ),
    "lean": (
        "leans",
        "leans back",
        "leans over",
        "is leaning",
        "tilts the body back",
        "rocks back",
        "leans backward",
        "is leaning back",
        "leans the upper body back",
        "tips the body over",
        "leans forward over something",
    ),
    "drop-down": (
        "drops down",
        "drops to the ground",
        "lets go and drops",
        "lowers down to the ground",
        "is dropping down",
        "comes down to the ground",
        "drops",
        "drops to the floor",
        "drops down from a bar",
        "lets go and lands on the ground",
        "is dropping to the ground",
    ),
    "jump-down": (
        "jumps down",
        "jumps down to the ground",
        "hops down",
        "jumps off",
        "is jumping down",
        "leaps down to the ground",
        "jumps down from up high",
        "hops down to the floor",
        "leaps off",
        "jumps off and lands on both feet",
    ),
    "pull-up": (
        "pulls up",
        "does a pull-up",
        "pulls the body up",
        "pulls up on a bar",
        "is pulling up",
        "hauls the body up",
        "does pull-ups",
        "is doing a pull-up",
        "hoists the body up",
        "pulls the chin up over a bar",
        "lifts the body up with the arms",
    ),
    "push-off": (
        "pushes off with the legs",
        "pushes off with the feet",
        "kicks off with the legs",
        "is pushing off",
        "pushes away with the legs",
        "shoves off with both feet",
        "pushes off",
        "pushes off against something",
        "is pushing off with the feet",
        "kicks off with both feet",
        "propels the body away with a push of the legs",
    ),
    # --- everyday (CMU subject 02) -------------------------------------------
    "balance": (
        "balances",
        "keeps the balance",
        "balances on one foot",
        "is balancing",
        "holds a balance",
        "steadies the body",
        "stays balanced",
        "is balancing on one foot",
        "stands on one leg",
        "keeps from tipping over",
        "tries to keep the balance",
    ),
    "bend-over": (
        "bends over",
        "bends forward",
        "bends down",
        "is bending over",
        "leans over at the waist",
        "stoops down",
        "stoops over",
        "bends at the waist",
        "is bending down",
        "bends the upper body down",
        "folds forward at the hips",
    ),
    "raise-arm": (
        "raises an arm",
        "lifts an arm",
        "lifts one arm up",
        "puts an arm up",
        "is raising an arm",
        "holds an arm up high",
        "raises one arm",
        "lifts an arm up",
        "is lifting an arm",
        "reaches one arm up",
        "puts one arm in the air",
    ),
    "wash": (
        "washes",
        "washes the body",
        "washes as if in the shower",
        "is washing",
        "scrubs the body",
        "takes a shower",
        "showers",
        "is showering",
        "washes up",
        "scrubs the arms and body",
        "rubs soap over the body",
    ),
}

#: The Bandai-Namco content labels (both corpora).
BANDAI_CONTENTS: frozenset[str] = frozenset(_CONTENT_PHRASES)
#: The actions of the extra sources that are not Bandai content labels.
EXTRA_ACTIONS: frozenset[str] = frozenset(_ACTION_PHRASES)
_CONTENT_PHRASES.update(_ACTION_PHRASES)


# ---------------------------------------------------------------------------
# Style table: styled subjects and adverbials
# ---------------------------------------------------------------------------

# Subjects for the "plain subject + adverbial" form.  Gender-neutral, so that
# they combine with every adverbial ("someone ... in a ladylike manner").
_PLAIN_SUBJECTS = (
    "a person",
    "someone",
    "somebody",
    "the person",
    "a human",
)

_NORMAL_SUBJECTS = (
    "a person",
    "someone",
    "a man",
    "a woman",
    "the person",
    "a human",
)

_MASCULINE_SUBJECTS = (
    "a masculine man",
    "a manly man",
    "a macho man",
    "a burly man",
    "a tough guy",
    "a man with a masculine bearing",
)
_MASCULINE_ADVERBS = (
    "in a masculine way",
    "in a manly manner",
    "in a macho way",
    "with a strong masculine posture",
    "with a broad masculine swagger",
    "like a tough guy",
)

_ELDERLY_SUBJECTS = (
    "an elderly person",
    "an old man",
    "an old woman",
    "a senior citizen",
    "an elderly man",
    "an aged person",
)
_ELDERLY_ADVERBS = (
    "slowly and stiffly",
    "with the stiffness of old age",
    "like an old person",
    "feebly",
    "in a frail elderly way",
    "with a slightly stooped back",
)

# (subjects, adverbials).  The normal style has no adverbials.
_STYLE_TABLE: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "normal": (_NORMAL_SUBJECTS, ()),
    "happy": (
        (
            "a happy person",
            "a cheerful man",
            "a joyful woman",
            "a smiling person",
            "someone in a good mood",
            "a cheerful person",
        ),
        (
            "happily",
            "cheerfully",
            "joyfully",
            "in a cheerful way",
            "with a big smile",
            "in high spirits",
        ),
    ),
    "sad": (
        (
            "a sad person",
            "an unhappy man",
            "a sorrowful woman",
            "a gloomy person",
            "someone who looks sad",
            "a dejected person",
        ),
        (
            "sadly",
            "gloomily",
            "in a dejected way",
            "with a heavy heart",
            "with drooping shoulders",
            "sorrowfully",
        ),
    ),
    "angry": (
        (
            "an angry person",
            "a furious man",
            "an annoyed woman",
            "an irritated person",
            "someone in a bad temper",
            "an angry man",
        ),
        (
            "angrily",
            "furiously",
            "in an angry manner",
            "with obvious irritation",
            "aggressively",
            "in a fit of anger",
        ),
    ),
    "proud": (
        (
            "a proud person",
            "a proud man",
            "a proud woman",
            "a self-assured person",
            "a haughty person",
            "someone full of pride",
        ),
        (
            "proudly",
            "confidently",
            "with the chest puffed out",
            "with a haughty air",
            "with the head held high",
            "in a self-important way",
        ),
    ),
    "not-confident": (
        (
            "a shy person",
            "a timid man",
            "an insecure woman",
            "a nervous person",
            "a person lacking confidence",
            "an unconfident person",
        ),
        (
            "timidly",
            "hesitantly",
            "shyly",
            "without confidence",
            "nervously",
            "in an unsure way",
        ),
    ),
    # Dataset 1 calls it "masculinity", dataset 2 "masculine".
    "masculinity": (_MASCULINE_SUBJECTS, _MASCULINE_ADVERBS),
    "masculine": (_MASCULINE_SUBJECTS, _MASCULINE_ADVERBS),
    "feminine": (
        (
            "a feminine woman",
            "a graceful woman",
            "a ladylike woman",
            "an elegant woman",
            "a feminine person",
            "a woman with feminine poise",
        ),
        (
            "in a feminine way",
            "gracefully",
            "elegantly",
            "in a ladylike manner",
            "daintily",
            "with feminine poise",
        ),
    ),
    # Moving like a small child (dataset 1).
    "childish": (
        (
            "a child",
            "a little kid",
            "a young child",
            "a small boy",
            "a little girl",
            "a playful child",
        ),
        (
            "playfully",
            "in a childish way",
            "like a little kid",
            "like a child",
            "with childlike energy",
            "in a bouncy childish manner",
        ),
    ),
    # A young person, not a child (dataset 2).
    "youthful": (
        (
            "a young person",
            "a youthful man",
            "a young woman",
            "a teenager",
            "a young man",
            "a youthful person",
        ),
        (
            "with youthful energy",
            "in a youthful way",
            "briskly",
            "with a youthful bounce",
            "like a young person",
            "with the vigor of youth",
        ),
    ),
    # Dataset 1 calls it "old", dataset 2 "elderly".
    "old": (_ELDERLY_SUBJECTS, _ELDERLY_ADVERBS),
    "elderly": (_ELDERLY_SUBJECTS, _ELDERLY_ADVERBS),
    "tired": (
        (
            "a tired person",
            "a weary man",
            "a fatigued woman",
            "a worn-out person",
            "someone who is tired",
            "a tired man",
        ),
        (
            "wearily",
            "tiredly",
            "sluggishly",
            "with heavy limbs",
            "as if tired",
            "with a tired slouch",
        ),
    ),
    # Stronger than "tired": completely drained (dataset 2).
    "exhausted": (
        (
            "an exhausted person",
            "a worn-out man",
            "an exhausted woman",
            "a completely drained person",
            "someone who is exhausted",
            "an exhausted man",
        ),
        (
            "with exhaustion",
            "as if completely exhausted",
            "wearily",
            "sluggishly",
            "with barely any strength remaining",
            "barely able to keep going",
        ),
    ),
    "active": (
        (
            "an energetic person",
            "an active man",
            "a lively woman",
            "a sporty person",
            "a vigorous person",
            "an active person",
        ),
        (
            "energetically",
            "with a lot of energy",
            "vigorously",
            "actively",
            "in a lively way",
            "with plenty of energy",
        ),
    ),
    # Exaggerated, theatrical, like a performer in a stage musical.
    "musical": (
        (
            "a musical performer",
            "a stage actor",
            "a theatrical performer",
            "a dramatic performer",
            "a performer in a musical",
            "a showy stage performer",
        ),
        (
            "theatrically",
            "dramatically",
            "like a musical performer",
            "with exaggerated theatrical flair",
            "as if on a musical stage",
            "in a showy theatrical way",
        ),
    ),
    # Huge and heavy.
    "giant": (
        (
            "a giant",
            "a huge giant",
            "an enormous person",
            "a towering giant",
            "a big heavy person",
            "a lumbering giant",
        ),
        (
            "heavily",
            "ponderously",
            "like a giant",
            "with heavy lumbering movements",
            "with the weight of a giant",
            "in a big heavy way",
        ),
    ),
    # "Chimpira" is Japanese slang for a small-time thug or street punk.
    "chimpira": (
        (
            "a street thug",
            "a punk",
            "a delinquent",
            "a hoodlum",
            "a small-time gangster",
            "a cocky young thug",
        ),
        (
            "like a thug",
            "with a cocky swagger",
            "in a thuggish way",
            "menacingly",
            "like a street punk",
            "with an intimidating attitude",
        ),
    ),
}


# Everyday synonyms of each style, added after the first six phrasings of each
# (issue 22: the phrasings must hold the words people use, not only the label).
_STYLE_SYNONYMS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "normal": (("an ordinary person", "an average person", "a typical person"), ()),
    "happy": (
        ("a glad person", "a merry man", "a delighted woman"),
        ("gladly", "merrily", "with delight"),
    ),
    "sad": (
        ("a miserable person", "a melancholy man", "a downcast woman"),
        ("miserably", "mournfully", "with a downcast look"),
    ),
    "angry": (
        ("an enraged person", "a fuming man", "a cross woman"),
        ("crossly", "in a rage", "with clenched fists"),
    ),
    "proud": (
        ("a confident person", "an arrogant man", "a dignified woman"),
        ("arrogantly", "boastfully", "with dignity"),
    ),
    "not-confident": (
        ("an anxious person", "a bashful man", "a meek woman"),
        ("anxiously", "meekly", "bashfully"),
    ),
    "masculine": (
        ("a brawny man", "a rugged man", "a muscular man"),
        ("ruggedly", "in a brawny way", "with a broad-shouldered bearing"),
    ),
    "feminine": (
        ("a dainty woman", "a poised lady", "a graceful lady"),
        ("with grace", "softly and gracefully", "in a girlish way"),
    ),
    "childish": (
        ("a small child", "a kid", "a young boy"),
        ("childishly", "like a small kid", "with a child's excitement"),
    ),
    "youthful": (
        ("a youngster", "a young adult", "a teen"),
        ("nimbly", "with a spring in the step", "in a fresh young way"),
    ),
    "elderly": (
        ("a senior", "an old lady", "an older man", "a pensioner"),
        ("stiffly", "with a stoop", "shakily"),
    ),
    "tired": (
        ("a sleepy person", "a drowsy man", "a fatigued person"),
        ("drowsily", "lethargically", "with a sleepy droop"),
    ),
    "exhausted": (
        ("a wiped-out man", "an overworked woman", "a depleted person"),
        ("limply", "with no energy to spare", "in total exhaustion"),
    ),
    "active": (
        ("a dynamic person", "a spirited man", "an athletic woman"),
        ("dynamically", "spiritedly", "with vigor"),
    ),
    "musical": (
        ("a showman", "a broadway performer", "an actor on stage"),
        ("flamboyantly", "with a flourish", "like on a broadway stage"),
    ),
    "giant": (
        ("a huge man", "a massive person", "a hulking figure"),
        ("like a colossus", "like a hulking brute", "with massive heavy movements"),
    ),
    "chimpira": (
        ("a gangster", "a ruffian", "a yakuza underling"),
        ("like a gangster", "with a menacing strut", "roughly"),
    ),
}
# The label pairs of the two corpora share their phrasings.
_STYLE_SYNONYMS["masculinity"] = _STYLE_SYNONYMS["masculine"]
_STYLE_SYNONYMS["old"] = _STYLE_SYNONYMS["elderly"]
for _style, (_subjects, _adverbs) in _STYLE_SYNONYMS.items():
    _STYLE_TABLE[_style] = (_STYLE_TABLE[_style][0] + _subjects, _STYLE_TABLE[_style][1] + _adverbs)


# More of the words people use for each style (issue 22): who does it (a role
# or a kind of person that moves that way), the manner (what the body does),
# and everyday synonyms, so that a prompt in other words than the label's
# still lands near a caption of the style.  Added after the phrasings above.
_STYLE_MORE: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "normal": (
        ("a regular person", "an ordinary man", "an ordinary woman", "a guy", "a lady",
         "a man in everyday clothes", "a plain ordinary person", "an average man"),
        (),
    ),
    "happy": (
        ("a beaming person", "an overjoyed man", "a gleeful woman", "a jolly man",
         "someone who just got good news", "a carefree person",
         "a thrilled woman", "a bubbly person", "an upbeat man"),
        ("gleefully", "with joy", "in a carefree way", "with a bounce of joy", "jauntily",
         "beaming with happiness", "as if delighted", "with a happy skip in the step",
         "in a jolly mood", "light-heartedly"),
    ),
    "sad": (
        ("a heartbroken person", "a grieving man", "a tearful woman", "a depressed person",
         "a forlorn man", "a mournful woman", "someone who just heard bad news", "a lonely person",
         "a despondent man"),
        ("dejectedly", "forlornly", "with the head hung low", "with slumped shoulders",
         "with a heavy sigh", "despondently", "as if grieving", "with a long face",
         "glumly", "with eyes cast down"),
    ),
    "angry": (
        ("a raging man", "an irate woman", "a livid person", "a seething man", "a hot-headed person",
         "an outraged woman", "someone boiling with rage", "an aggressive person",
         "a frustrated man"),
        ("irately", "in fury", "with stomping steps", "in a huff", "with a scowl", "hotly",
         "with barely contained rage", "with sharp jerky movements", "explosively",
         "as if ready to pick a fight"),
    ),
    "proud": (
        ("a smug person", "a conceited man", "a vain woman", "a king", "a queen", "a victorious athlete",
         "a self-satisfied man", "a boastful person", "a champion", "a pompous man"),
        ("smugly", "triumphantly", "with the nose in the air", "with the chin up", "majestically",
         "with a swagger of pride", "in a stately way", "pompously", "with a straight proud back",
         "like a king"),
    ),
    "not-confident": (
        ("a nervous wreck", "an embarrassed man", "a self-conscious woman", "a frightened person",
         "an uneasy man", "a hesitant woman", "a diffident person",
         "an awkward teenager", "a worried person"),
        ("awkwardly", "uncertainly", "self-consciously", "with a hunched timid posture",
         "sheepishly", "warily", "with small unsure movements", "uneasily",
         "as if afraid to be seen", "with the eyes on the floor"),
    ),
    "masculine": (
        ("a soldier", "a bodybuilder", "a lumberjack", "a cowboy", "a strong man", "a tough man",
         "a big strong guy", "a man's man", "a bouncer", "a stocky man"),
        ("with a wide stance", "with broad shoulders squared", "forcefully", "powerfully",
         "with a strong stride", "with heavy confident steps", "with the shoulders thrown back",
         "like a soldier", "in a tough guy manner", "like a real man"),
    ),
    "feminine": (
        ("a ballerina", "a fashion model", "an elegant lady", "a graceful dancer", "a princess",
         "a woman in high heels", "a refined lady", "a delicate woman", "a lady", "a girly woman"),
        ("swinging her hips", "with swaying hips", "delicately", "with light graceful steps",
         "like a model on a catwalk", "with dainty steps", "in an elegant ladylike way",
         "lightly and gracefully", "with a graceful sway", "like a lady"),
    ),
    "childish": (
        ("a five-year-old", "a little boy", "a schoolkid", "a small girl",
         "a boy", "a girl", "a preschooler", "an excited kid", "a child at play"),
        ("like a toddler", "with a bouncy skip", "like a kid at play", "excitedly like a child",
         "with clumsy childlike steps", "immaturely", "in a kiddish way", "bouncily",
         "like a small child would", "with a child's enthusiasm"),
    ),
    "youthful": (
        ("a student", "a college student", "a teenage girl", "a teenage boy", "a young athlete",
         "a young adult", "a fit young man", "a sprightly young woman", "a twenty-year-old",
         "an adolescent"),
        ("youthfully", "with a youthful spring", "with a light quick step", "spryly", "sprightly",
         "with young energy", "with the ease of youth", "in a fresh lively way",
         "like a teenager", "with a young bounce"),
    ),
    "elderly": (
        ("a grandfather", "a grandpa", "a granny", "an old person",
         "a frail old man", "a ninety-year-old", "a hunched old woman", "an old-timer",
         "an aged man"),
        ("frailly", "with a hunched back", "bent over with age", "with small shuffling steps",
         "carefully like an old person", "with aching joints", "unsteadily", "doddering",
         "hunched and frail", "with old stiff legs"),
    ),
    "tired": (
        ("a sleepy man", "a yawning person", "a weary woman", "a drowsy person",
         "someone after a long day", "a worker at the end of a shift", "a fatigued man",
         "a listless person", "a run-down woman", "a tired worker"),
        ("listlessly", "with drooping eyelids", "half asleep", "languidly", "with a lazy droop",
         "heavily after a long day", "without much energy", "sleepily", "in a tired way",
         "with a tired sag"),
    ),
    "exhausted": (
        ("a drained person", "a spent man", "a weary runner", "a marathon runner at the finish",
         "a worn-out woman", "an exhausted jogger", "a dead-tired man", "someone on the verge of collapse",
         "a burnt-out person", "a fatigued athlete"),
        ("with heavy dragging steps", "dragging the feet", "completely drained", "as if about to collapse",
         "with the last of the strength", "utterly spent", "panting and drained", "with heavy legs",
         "with total fatigue", "staggering with exhaustion"),
    ),
    "active": (
        ("a peppy person", "a sprightly man", "an energetic woman", "a fitness trainer",
         "an athlete", "a sporty man", "a bouncy person", "a hyperactive person",
         "a go-getter", "a lively person"),
        ("peppily", "briskly and energetically", "with a bounce", "zestfully", "with gusto",
         "full of energy", "with pep", "with big energetic movements", "with bounding steps",
         "enthusiastically"),
    ),
    "musical": (
        ("a broadway star", "a stage performer", "an opera singer", "a theatre actor",
         "a show dancer", "a musical actor", "an entertainer", "a performer on stage",
         "a drama queen", "a song and dance man"),
        ("with grand theatrical gestures", "showily", "with a big flourish", "expressively",
         "with over-the-top gestures", "as if performing for an audience", "in a showbiz way",
         "like a stage actor", "extravagantly", "with dramatic flair"),
    ),
    "giant": (
        ("an ogre", "a troll", "a huge heavy man", "a hulk", "a towering figure", "a colossal man",
         "a heavyweight", "a big lumbering person", "a monster of a man", "a titan"),
        ("lumberingly", "with huge heavy steps", "with slow massive strides", "like an ogre",
         "like a troll", "stomping heavily", "with ground-shaking steps", "hulkingly",
         "with great heavy movements", "like a heavy brute"),
    ),
    "chimpira": (
        ("a thug", "a hooligan", "a gang member", "a bully", "a yakuza",
         "a low-level gangster", "a tough punk", "a troublemaker", "a delinquent teenager"),
        ("with a thuggish strut", "swaggering", "with a cocky strut", "like a gang member",
         "like a bully", "provocatively", "like a hooligan", "with a slouching swagger",
         "with a menacing attitude", "threateningly"),
    ),
}
_STYLE_MORE["masculinity"] = _STYLE_MORE["masculine"]
_STYLE_MORE["old"] = _STYLE_MORE["elderly"]

# What the person *is* or *looks*, for the state forms of captions_for: "a
# person walks forward, looking worn out", "someone who is worn out walks
# forward", "a person walks forward. the person looks worn out".
_STYLE_STATES: dict[str, tuple[str, ...]] = {
    "normal": (),
    "happy": ("happy", "cheerful", "joyful", "delighted", "glad", "in a great mood", "overjoyed"),
    "sad": ("sad", "unhappy", "sorrowful", "downcast", "gloomy", "heartbroken", "depressed"),
    "angry": ("angry", "furious", "annoyed", "irritated", "mad", "livid", "enraged"),
    "proud": ("proud", "confident", "self-assured", "smug", "arrogant", "full of pride", "triumphant"),
    "not-confident": ("shy", "timid", "nervous", "insecure", "unsure", "anxious", "self-conscious"),
    "masculine": ("manly", "masculine", "macho", "tough", "burly", "strong"),
    "feminine": ("feminine", "graceful", "elegant", "ladylike", "dainty", "poised"),
    "childish": ("childish", "like a little kid", "playful", "childlike", "like a toddler"),
    "youthful": ("young", "youthful", "spry", "full of youth", "sprightly"),
    "elderly": ("old", "elderly", "frail", "aged", "stiff with age", "hunched with age"),
    "tired": ("tired", "sleepy", "drowsy", "fatigued", "weary", "lethargic", "run down"),
    "exhausted": ("exhausted", "drained", "spent", "worn out", "wiped out", "completely exhausted",
                  "dead tired"),
    "active": ("energetic", "active", "lively", "peppy", "full of energy", "spirited", "vigorous"),
    "musical": ("theatrical", "dramatic", "showy", "over the top", "flamboyant"),
    "giant": ("huge", "enormous", "gigantic", "massive", "huge and heavy", "hulking"),
    "chimpira": ("cocky", "menacing", "thuggish", "tough and cocky", "like a thug", "threatening"),
}
_STYLE_STATES["masculinity"] = _STYLE_STATES["masculine"]
_STYLE_STATES["old"] = _STYLE_STATES["elderly"]

for _style, (_subjects, _adverbs) in _STYLE_MORE.items():
    _have_s, _have_a = _STYLE_TABLE[_style]
    _STYLE_TABLE[_style] = (_have_s + tuple(s for s in _subjects if s not in _have_s),
                            _have_a + tuple(a for a in _adverbs if a not in _have_a))

#: Labels the two Bandai corpora give the same style under two names (dataset 1's
#: "old" and "masculinity" are dataset 2's "elderly" and "masculine"); they share
#: their phrasings, so no text can tell them apart, and the evaluator's probe and
#: the benchmarks treat each pair as one style.
STYLE_ALIASES: dict[str, str] = {"old": "elderly", "masculinity": "masculine"}


def canonical_style(style: str) -> str:
    """The one name of a style that two corpora label differently (``"old"`` -> ``"elderly"``)."""
    return STYLE_ALIASES.get(style, style)


#: Every content label of both corpora and every action of the extra sources.
KNOWN_CONTENTS: frozenset[str] = frozenset(_CONTENT_PHRASES)
#: Every style label of both corpora.
KNOWN_STYLES: frozenset[str] = frozenset(_STYLE_TABLE)


# ---------------------------------------------------------------------------
# Look-ups
# ---------------------------------------------------------------------------

def _check_content(content: str) -> str:
    if not isinstance(content, str) or content.strip().lower() not in KNOWN_CONTENTS:
        raise CaptionError(
            f"unknown content label {content!r}; known contents are: "
            + ", ".join(sorted(KNOWN_CONTENTS))
        )
    return content.strip().lower()


def _check_style(style: str) -> str:
    if not isinstance(style, str) or style.strip().lower() not in KNOWN_STYLES:
        raise CaptionError(
            f"unknown style label {style!r}; known styles are: "
            + ", ".join(sorted(KNOWN_STYLES))
        )
    return style.strip().lower()


def content_phrases(content: str) -> tuple[str, ...]:
    """Verb phrases (third person singular) describing *content*.

    Raises :class:`~core.errors.CaptionError` for an unknown label.
    """
    return _CONTENT_PHRASES[_check_content(content)]


def style_subjects(style: str) -> tuple[str, ...]:
    """Singular subject noun phrases carrying *style* ("an old man")."""
    return _STYLE_TABLE[_check_style(style)][0]


def style_adverbs(style: str) -> tuple[str, ...]:
    """Adverbs and adverbial phrases carrying *style*; empty for ``normal``."""
    return _STYLE_TABLE[_check_style(style)][1]


def style_states(style: str) -> tuple[str, ...]:
    """What a person of *style* is or looks ("worn out", "peppy"); empty for ``normal``."""
    return _STYLE_STATES[_check_style(style)]


def style_phrases(style: str) -> tuple[str, ...]:
    """All phrasings of *style*: its subjects, its adverbials, then its states ("worn out").

    Raises :class:`~core.errors.CaptionError` for an unknown label.
    """
    style = _check_style(style)
    subjects, adverbs = _STYLE_TABLE[style]
    return subjects + adverbs + _STYLE_STATES[style]


def mirror_label(content: str) -> str:
    """Content label of the left/right mirror image of a *content* clip.

    ``"wave-left-hand"`` -> ``"wave-right-hand"``, ``"walk-turn-left"`` ->
    ``"walk-turn-right"``, ``"walk-left"`` -> ``"walk-right"`` and back; every
    other known label is returned unchanged.  A sequence of actions (an extra
    clip's ``"crouch+lie-down"``, :class:`ExtraCaption`) is mirrored action by
    action.  Raises :class:`~core.errors.CaptionError` for an unknown label.
    """
    if "+" in content:
        return "+".join(mirror_label(a) for a in content.split("+"))
    label = _check_content(content)
    return "-".join(_OPPOSITE.get(part, part) for part in label.split("-"))


# ---------------------------------------------------------------------------
# Caption generation
# ---------------------------------------------------------------------------

# Relative weights of the four forms in captions_for.
_FORM_WEIGHTS = {"subject": 4, "adverb": 4, "both": 2, "state": 3}

# The state forms: what the person is or looks, beside the verb phrase.
_STATE_FORMS = (
    "{subject} {vp}, looking {state}",
    "{subject} who is {state} {vp}",
    "{subject} {vp}. they look {state}",
    "{subject} {vp}. the person seems {state}",
)


def _attach_adverb(vp: str, adverb: str, before: bool) -> str:
    """Combine a verb phrase with a style adverbial (see module docstring)."""
    if " " in adverb:
        return f"{vp} {adverb}"
    if vp.split()[-1].endswith("ly"):
        before = True
    if not before:
        return f"{vp} {adverb}"
    if vp.startswith("is "):
        return f"is {adverb} {vp[3:]}"
    return f"{adverb} {vp}"


_GENERIC_WORDS = frozenset({"person", "someone", "with", "like", "that", "who"})


def _repeats_style(subject: str, adverb: str) -> bool:
    """Whether *adverb* repeats a style word of *subject* ("active ... actively")."""
    stems = {w[:5] for w in subject.split() if len(w) >= 4 and w not in _GENERIC_WORDS}
    return any(w[:5] in stems for w in adverb.split() if len(w) >= 4)


def _clean(text: str) -> str:
    return " ".join(text.split()).lower().rstrip(".!?,;:")


@functools.lru_cache(maxsize=None)
def _candidates(vp: str, style: str) -> dict[str, tuple[str, ...]]:
    """Every caption of each form for one verb phrase, in table order (made once per pair: a data
    build asks for the same pairs thousands of times)."""
    return {name: tuple(pool) for name, pool in _candidate_lists(vp, style).items()}


def _candidate_lists(vp: str, style: str) -> dict[str, list[str]]:
    subjects, adverbs = _STYLE_TABLE[style]
    if not adverbs:
        return {"subject": [_clean(f"{s} {vp}") for s in subjects]}
    forms: dict[str, list[str]] = {
        "subject": [_clean(f"{s} {vp}") for s in subjects],
        "adverb": [],
        "both": [],
    }
    for adverb in adverbs:
        for before in (False, True):
            if before and " " in adverb:
                continue
            phrase = _attach_adverb(vp, adverb, before)
            forms["adverb"] += [_clean(f"{s} {phrase}") for s in _PLAIN_SUBJECTS]
            forms["both"] += [
                _clean(f"{s} {phrase}") for s in subjects if not _repeats_style(s, adverb)
            ]
        if " " not in adverb:  # "wearily, a person walks forward"
            forms["adverb"] += [_clean(f"{adverb}, {s} {vp}") for s in _PLAIN_SUBJECTS]
    states = _STYLE_STATES[style]
    if states:
        forms["state"] = [_clean(form.format(subject=s, vp=vp, state=state))
                          for form in _STATE_FORMS for state in states for s in _PLAIN_SUBJECTS
                          if not (state.startswith("like ") and " is " in form)]
    return forms


def captions_for(content: str, style: str, n: int = 8, seed: int = 0) -> list[str]:
    """Return *n* distinct captions for a clip labelled (*content*, *style*).

    The captions follow the grammar of the module docstring and cycle
    through the content's phrasings, so that the first ``len(phrasings)``
    captions all use a different verb phrase.  The result depends only on
    the arguments: the generator is seeded from ``zlib.crc32`` of
    ``"{content}|{style}|{seed}"``, and a smaller *n* gives a prefix of the
    captions of a larger one.

    Raises :class:`~core.errors.CaptionError` for an unknown content or
    style label and :class:`ValueError` when *n* is negative or larger than
    the number of distinct captions the tables can form for the pair.
    """
    content = _check_content(content)
    style = _check_style(style)
    return _draw(_CONTENT_PHRASES[content], f"({content!r}, {style!r})", f"{content}|{style}|{seed}", style, n)


def _draw(vps: tuple[str, ...], what: str, key: str, style: str, n: int) -> list[str]:
    """*n* distinct captions of verb phrases *vps* in *style*, drawn by a generator seeded from *key*
    (:func:`captions_for`); *what* names the pair in errors."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")

    rng = random.Random(zlib.crc32(key.encode("utf-8")))
    pools: list[dict[str, list[str]]] = []
    for vp in vps:
        forms = {name: list(pool) for name, pool in _candidates(vp, style).items()}
        for pool in forms.values():
            rng.shuffle(pool)
        pools.append(forms)
    rng.shuffle(pools)

    available = len({c for forms in pools for pool in forms.values() for c in pool})
    if n > available:
        raise ValueError(f"asked for {n} captions of {what} but only {available} distinct ones can be formed")

    captions: list[str] = []
    seen: set[str] = set()
    turn = 0
    while len(captions) < n:
        pools = [forms for forms in pools if any(forms.values())]
        forms = pools[turn % len(pools)]
        turn += 1
        names = [name for name, pool in forms.items() if pool]
        name = rng.choices(names, weights=[_FORM_WEIGHTS[x] for x in names])[0]
        caption = forms[name].pop()
        if caption not in seen:
            seen.add(caption)
            captions.append(caption)
    return captions


# Turns that name no side ("walks in a circle"): a turn either way, as big as the content's.  They
# are no clip's caption (a side-labelled content names its side, and the diffusion learns which
# way from that); the travel head learns from them how fast a turn of no given side turns
# (core.train.travel), so that "a person walks in a circle" circles.
_WALK_TURN_SIDELESS = (
    "walks in a circle",
    "walks round in a circle",
    "walks in a curve",
    "turns while walking",
    "walks along a curved path",
    "keeps turning while walking",
    "walks around in circles",
)
_RUN_TURN_SIDELESS = (
    "runs in a circle",
    "runs round in a circle",
    "runs in a curve",
    "turns while running",
    "runs along a curved path",
)
_TURN_SIDELESS = (
    "turns on the spot",
    "turns in place",
    "turns around on the spot",
    "turns to face another way",
)
_SIDELESS_TURNS: dict[str, tuple[str, ...]] = {
    "walk-turn-left": _WALK_TURN_SIDELESS, "walk-turn-right": _WALK_TURN_SIDELESS,
    "run-turn-left": _RUN_TURN_SIDELESS, "run-turn-right": _RUN_TURN_SIDELESS,
    "turn-left": _TURN_SIDELESS, "turn-right": _TURN_SIDELESS,
}


def sideless_turn_captions(content: str, style: str, n: int = 4, seed: int = 0) -> list[str]:
    """*n* captions of the turn of a (*content*, *style*) clip that name no side ("an old man walks
    in a circle"), or ``[]`` for a content that does not turn one way (a sequence of actions
    included).  Mirroring leaves them as they are (:func:`mirror_caption`), and the left and right
    contents share them.  A style of ``""`` (a source with no style) gives plain subjects.

    Raises :class:`~core.errors.CaptionError` for an unknown style, :class:`ValueError` as
    :func:`captions_for` does.
    """
    style = _check_style(style or "normal")
    vps = _SIDELESS_TURNS.get(content)
    if vps is None:
        return []
    return _draw(vps, f"sideless ({content!r}, {style!r})", f"sideless|{content.rsplit('-', 1)[0]}|{style}|{seed}",
                 style, n)


# ---------------------------------------------------------------------------
# Captions of the extra sources (ACCAD, CMU, DeepMimic)
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ExtraCaption:
    """The actions and captions of one clip of an extra source.

    ``actions``: content labels (:data:`KNOWN_CONTENTS`) in the order the
    clip performs them, e.g. ``("run", "hop", "walk")``.  ``captions``: that
    many distinct phrasings as :func:`extra_captions` was asked for.
    """

    actions: tuple[str, ...]
    captions: tuple[str, ...]


# --- ACCAD: performer, take code, CamelCase action --------------------------

_ACCAD_NAME = re.compile(r"^(Female|Male)\d+_[A-Z]\d+_(?:S\d+_)?([A-Za-z0-9]+?)(?:_Take_\d+|_Working)?$")

# Word sequences of an ACCAD name (lower case, after the fixes below) and the
# actions they stand for.  Longest match first; "forward" on its own repeats
# the last way of moving the name named ("WalkBackwardsStopForwards": walks
# backward, stops, walks forward).
_ACCAD_WORDS: dict[tuple[str, ...], tuple[str, ...]] = {
    ("stand",): ("stand",),
    ("stop",): ("stand",),
    ("wait",): ("idle",),
    ("sway",): ("sway",),
    ("swing",): ("swing-arms",),
    ("swing", "arms"): ("swing-arms",),
    ("look",): ("look-around",),
    ("look", "around"): ("look-around",),
    ("conversation", "gestures"): ("gesture",),
    ("random", "stuff"): ("random-moves",),
    # ACCAD's "Urban" take: the name says nothing more than general movement.
    ("urban",): ("random-moves",),
    ("pick", "up", "box"): ("pick-up",),
    ("pick", "up"): ("pick-up",),
    ("put", "down", "box"): ("put-down",),
    ("lift", "box"): ("lift",),
    ("crouch",): ("crouch",),
    ("lie",): ("lie-down",),
    ("lie", "down"): ("lie-down",),
    ("crawl",): ("crawl",),
    ("crawl", "forward"): ("crawl",),
    ("crawl", "backward"): ("crawl-back",),
    ("crawl", "backwards"): ("crawl-back",),
    ("skip",): ("skip",),
    ("skipping",): ("skip",),
    ("hop",): ("hop",),
    ("leap",): ("leap",),
    ("jump",): ("jump",),
    ("cartwheel",): ("cartwheel",),
    ("walk",): ("walk",),
    ("walk", "back"): ("walk-back",),
    ("walk", "backwards"): ("walk-back",),
    ("walk", "turn", "left"): ("walk-turn-left",),
    ("walk", "turn", "right"): ("walk-turn-right",),
    ("walk", "turn", "around"): ("walk", "turn-around"),
    ("walk", "turn", "change"): ("walk", "change-direction"),
    ("walk", "turn", "change", "direction"): ("walk", "change-direction"),
    ("walk", "with", "box"): ("carry",),
    ("run",): ("run",),
    ("run", "forward"): ("run",),
    ("run", "back"): ("run-back",),
    ("run", "backwards"): ("run-back",),
    ("run", "turn", "left"): ("run-turn-left",),
    ("run", "turn", "right"): ("run-turn-right",),
    ("run", "turn", "around"): ("run", "turn-around"),
    ("run", "change", "direction"): ("run", "change-direction"),
    ("run", "turn", "change", "direction"): ("run", "change-direction"),
    ("run", "with", "box"): ("carry-run",),
    ("turn",): ("turn-around",),
    ("turn", "forward"): ("turn-around",),
    ("turn", "forwards"): ("turn-around",),
    ("turn", "left"): ("turn-left",),
    ("turn", "right"): ("turn-right",),
    ("side", "step", "left"): ("walk-left",),
    ("side", "step", "right"): ("walk-right",),
    ("quick", "side", "step", "left"): ("walk-left",),
    ("quick", "side", "step", "right"): ("walk-right",),
}
_ACCAD_LONGEST = max(len(k) for k in _ACCAD_WORDS)
# Spelling in the names: "WalkTrunChange", "CartWheel", "RunToPickupBox".
_ACCAD_FIXES = {("trun",): ("turn",), ("cart", "wheel"): ("cartwheel",), ("pickup",): ("pick", "up")}


def _accad_words(action: str) -> list[str]:
    """``"Run2Hop2WalkT2"`` -> ``["run", "to", "hop", "to", "walk"]`` (takes and numbers dropped)."""
    text = re.sub(r"(?<=[a-z])2(?=[A-Z])", "To", action)  # "Run2Hop2Walk": 2 is "to"
    text = re.sub(r"(?<=[a-z])T\d+$", "", text)            # "SwayT2": take 2
    text = re.sub(r"\d+", "", text)                         # "Walk1", "TurnLeft90"
    if not re.fullmatch(r"(?:[A-Z][a-z]*)+", text):
        return []
    words = [w.lower() for w in re.findall(r"[A-Z][a-z]*", text)]
    out: list[str] = []
    i = 0
    while i < len(words):
        for old, new in _ACCAD_FIXES.items():
            if tuple(words[i:i + len(old)]) == old:
                out += new
                i += len(old)
                break
        else:
            out.append(words[i])
            i += 1
    return out


def _accad_actions(name: str) -> tuple[str, ...]:
    match = _ACCAD_NAME.match(name)
    words = _accad_words(match.group(2)) if match else []
    if not words:
        raise CaptionError(f"{name!r} is not an ACCAD clip name (Performer1_Code_ActionInCamelCase)")
    actions: list[str] = []
    last_gait = "walk"
    i = 0
    while i < len(words):
        if words[i] == "to":
            i += 1
            continue
        if words[i] in ("forward", "forwards"):
            actions.append(last_gait)
            i += 1
            continue
        for size in range(min(_ACCAD_LONGEST, len(words) - i), 0, -1):
            key = tuple(words[i:i + size])
            if key in _ACCAD_WORDS:
                actions += _ACCAD_WORDS[key]
                if key[0] in ("walk", "run"):
                    last_gait = key[0]
                i += size
                break
        else:
            raise CaptionError(f"ACCAD clip {name!r}: no action is known for the word {words[i]!r}")
    return _dedupe(actions)


def _dedupe(actions: list[str]) -> tuple[str, ...]:
    """Drop an action that repeats the one before it ("sit, dangle legs": sit)."""
    return tuple(a for i, a in enumerate(actions) if i == 0 or a != actions[i - 1])


# --- DeepMimic: humanoid3d_<clip> -------------------------------------------

_DEEPMIMIC_CLIPS: dict[str, tuple[str, ...]] = {
    "backflip": ("backflip",),
    "cartwheel": ("cartwheel",),
    "crawl": ("crawl",),
    "dance_a": ("dance",),
    "dance_b": ("dance",),
    "dance_spin": ("dance-spin",),
    "getup_facedown": ("get-up-face-down",),
    "getup_faceup": ("get-up-face-up",),
    "jog": ("jog",),
    "jump": ("jump",),
    "kick": ("kick",),
    "punch": ("punch",),
    "roll": ("roll",),
    "run": ("run",),
    "sideflip": ("sideflip",),
    "spin": ("spin",),
    "spinkick": ("spinkick",),
    "stealthy_walk": ("sneak",),
    "walk": ("walk",),
    "zombie_walk": ("zombie-walk",),
}


def _deepmimic_actions(name: str) -> tuple[str, ...]:
    clip = name[len("humanoid3d_"):] if name.startswith("humanoid3d_") else name
    if clip == "character":
        raise CaptionError(f"{name!r} is DeepMimic's character file (the skeleton), not a motion clip")
    if clip not in _DEEPMIMIC_CLIPS:
        raise CaptionError(
            f"{name!r} is not a known DeepMimic clip; known clips are: "
            + ", ".join("humanoid3d_" + c for c in sorted(_DEEPMIMIC_CLIPS))
        )
    return _DEEPMIMIC_CLIPS[clip]


# --- CMU: the index text of the trial and its KIT-ML sentences ---------------

_CMU_TRIAL = re.compile(r"^\d{2,3}_\d{2,3}$")
# Where a description's "place - ..." prefix puts the subject.
_CMU_PLACES = {"playground": "on a playground"}
# Each comma-separated clause of the CMU index text: (action, verb phrase).
_CMU_CLAUSES: dict[str, tuple[str, str]] = {
    "walk": ("walk", "walks"),
    "walk on uneven terrain": ("walk", "walks on uneven terrain"),
    "run/jog": ("run", "runs"),
    "jump": ("jump", "jumps"),
    "forward jumps": ("jump", "jumps forward"),
    "jump down": ("jump-down", "jumps down"),
    "balance": ("balance", "balances"),
    "turn around": ("turn-around", "turns around"),
    "punch/strike": ("punch", "punches"),
    "swordplay": ("swordplay", "does swordplay"),
    "bend over": ("bend-over", "bends over"),
    "scoop up": ("pick-up", "scoops something up"),
    "rise": ("stand-up", "rises"),
    "lift arm": ("raise-arm", "lifts an arm"),
    "wash self": ("wash", "washes"),
    "climb": ("climb", "climbs"),
    "descend": ("climb-down", "climbs down"),
    "hang": ("hang", "hangs"),
    "dangle": ("hang", "dangles"),
    "swing": ("swing", "swings"),
    "go under": ("crawl-under", "goes under"),
    "sit": ("sit", "sits"),
    "dangle legs": ("sit", "dangles the legs"),
    "rock back": ("lean", "rocks back"),
    "lean back": ("lean", "leans back"),
    "lean over": ("lean", "leans over"),
    "drop": ("drop-down", "drops down"),
    "lower self to ground": ("drop-down", "lowers down to the ground"),
    "pull up": ("pull-up", "pulls up"),
    "hold self up with arms straight": ("pull-up", "holds the body up on straight arms"),
    "legs push off against": ("push-off", "pushes off with the legs"),
}
# Words of a KIT-ML sentence and the action they name, for a trial without
# an index text.
_SENTENCE_WORDS: tuple[tuple[re.Pattern[str], str], ...] = tuple(
    (re.compile(rf"\b(?:{pattern})\b"), action) for pattern, action in (
        (r"walk(?:s|ing)?", "walk"),
        (r"run(?:s|ning)?|jog(?:s|ging)?", "run"),
        (r"hop(?:s|ping)?|jump(?:s|ing)?", "jump"),
        (r"turn(?:s|ing)? around", "turn-around"),
        (r"climb(?:s|ing)?", "climb"),
        (r"hang(?:s|ing)?", "hang"),
        (r"pick(?:s|ing)? \w+ up|pick(?:s|ing)? up", "pick-up"),
        (r"punch(?:es|ing)?", "punch"),
        (r"kick(?:s|ing)?", "kick"),
        (r"sit(?:s|ting)?", "sit"),
        (r"shower|wash(?:es|ing)?", "wash"),
    )
)


def _cmu_description(name: str, description: str) -> tuple[tuple[str, ...], str]:
    """The actions of a CMU index text and its caption ("a person on a playground climbs, then sits")."""
    text = " ".join(description.lower().split())
    place = ""
    if " - " in text:
        where, _, text = text.partition(" - ")
        if where not in _CMU_PLACES:
            raise CaptionError(f"CMU trial {name}: no setting is known for {where!r} in {description!r}")
        place = " " + _CMU_PLACES[where]
    clauses = [c.strip() for c in text.split(",") if c.strip()]
    if not clauses:
        raise CaptionError(f"CMU trial {name}: its description {description!r} names no action")
    unknown = [c for c in clauses if c not in _CMU_CLAUSES]
    if unknown:
        raise CaptionError(f"CMU trial {name}: no action is known for {unknown[0]!r} in {description!r}")
    actions = _dedupe([_CMU_CLAUSES[c][0] for c in clauses])
    caption = f"a person{place} " + ", then ".join(_CMU_CLAUSES[c][1] for c in clauses)
    return actions, caption


def _clean_sentence(text: str) -> str:
    """A KIT-ML sentence in the caption convention: lower case, single spaced, no final stop."""
    text = _clean(text)
    if text.startswith("person "):
        text = "a " + text
    return text


def _sentence_actions(sentences: tuple[str, ...]) -> tuple[str, ...]:
    found = []
    for sentence in sentences:
        text = sentence.lower()
        found += sorted((m.start(), action) for pattern, action in _SENTENCE_WORDS
                        for m in pattern.finditer(text))
    return _dedupe([action for _, action in found])


# --- phrasing -----------------------------------------------------------------

_NEUTRAL_SUBJECTS = ("a person", "someone", "somebody", "the person", "a human")
_PERFORMER_SUBJECTS = {
    "female": ("a woman", "a person", "someone", "the woman", "a lady"),
    "male": ("a man", "a person", "someone", "the man", "a guy"),
}


def _action_captions(actions: tuple[str, ...], subjects: tuple[str, ...],
                     rng: random.Random, n: int, seen: set[str]) -> list[str]:
    """Up to *n* new captions "SUBJECT VP1, then VP2, then ..." not in *seen*.

    The first rounds cycle through every table's phrasings, so early captions
    use different ones; after that the phrasings are drawn at random.  In a
    sequence the progressive phrasings ("is walking forward") are left out,
    since "runs, then is walking" does not read.
    """
    many = len(actions) > 1
    tables = []
    for action in actions:
        phrases = [p for p in _CONTENT_PHRASES[action] if not (many and p.startswith("is "))]
        rng.shuffle(phrases)
        tables.append(phrases)
    subjects = list(subjects)
    rng.shuffle(subjects)
    joiners = (", then ", " and then ") if len(actions) == 2 else (", then ",)
    rounds = max(len(t) for t in tables)
    out: list[str] = []
    for k in range(50 * n + 100):
        if len(out) == n:
            break
        if k < rounds:
            vps = [t[k % len(t)] for t in tables]
            subject, joiner = subjects[k % len(subjects)], joiners[k % len(joiners)]
        else:
            vps = [rng.choice(t) for t in tables]
            subject, joiner = rng.choice(subjects), rng.choice(joiners)
        caption = _clean(f"{subject} " + joiner.join(vps))
        if caption not in seen:
            seen.add(caption)
            out.append(caption)
    return out


_SOURCES = ("accad", "cmu", "deepmimic")


def extra_captions(source: str, name: str, description: str | None = None,
                   sentences: tuple[str, ...] = (), n: int = 8, seed: int = 0) -> ExtraCaption:
    """Actions and *n* distinct captions of one clip of an extra source.

    *source* is ``"accad"`` (*name*: the file stem, ``"Male1_C04_RunToHopToWalk"``),
    ``"cmu"`` (*name*: the trial, ``"02_01"``; *description*: its CMU index
    text; *sentences*: its KIT-ML sentences, if any) or ``"deepmimic"``
    (*name*: the clip stem, ``"humanoid3d_cartwheel"``).  See the module
    docstring for what each source's captions are made of.  Deterministic:
    seeded from ``zlib.crc32`` of ``"{source}|{name}|{seed}"``, and a smaller
    *n* gives a prefix of a larger one's captions.

    Raises :class:`~core.errors.CaptionError` for an unknown source, a name
    that is not one of the source's clip names, or a name or description
    with a word no action is known for (the message names it), and
    :class:`ValueError` when *n* is negative or more than the distinct
    captions the tables can form.
    """
    if not isinstance(source, str) or source.strip().lower() not in _SOURCES:
        raise CaptionError(f"unknown motion source {source!r}; known sources are: " + ", ".join(_SOURCES))
    source = source.strip().lower()
    if not isinstance(name, str) or not name.strip():
        raise CaptionError(f"{source} clip name {name!r} is empty")
    name = name.strip()
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")

    fixed: list[str] = []        # captions taken from the source's own text, first
    subjects = _NEUTRAL_SUBJECTS
    if source == "accad":
        actions = _accad_actions(name)
        subjects = _PERFORMER_SUBJECTS[_ACCAD_NAME.match(name).group(1).lower()]
    elif source == "deepmimic":
        actions = _deepmimic_actions(name)
    else:
        if not _CMU_TRIAL.match(name):
            raise CaptionError(f"{name!r} is not a CMU trial name (subject_trial, e.g. 02_01)")
        fixed += [_clean_sentence(s) for s in sentences if isinstance(s, str) and _clean(s)]
        if description is not None and description.strip():
            actions, caption = _cmu_description(name, description)
            fixed.append(caption)
        else:
            actions = _sentence_actions(tuple(sentences))
            if not actions:
                raise CaptionError(f"CMU trial {name}: it has no description, and no action is "
                                   "known in its sentences")

    captions: list[str] = []
    seen: set[str] = set()
    for caption in fixed:
        if caption not in seen:
            seen.add(caption)
            captions.append(caption)
    captions = captions[:n]
    rng = random.Random(zlib.crc32(f"{source}|{name}|{seed}".encode("utf-8")))
    captions += _action_captions(actions, subjects, rng, n - len(captions), seen)
    if len(captions) < n:
        raise ValueError(f"asked for {n} captions of {source} clip {name!r} but only "
                         f"{len(captions)} distinct ones can be formed")
    return ExtraCaption(actions, tuple(captions))


def mirror_extra(caption: ExtraCaption) -> ExtraCaption:
    """The :class:`ExtraCaption` of the left/right mirror image of a clip.

    Actions through :func:`mirror_label` (``walk-turn-left`` ->
    ``walk-turn-right``), captions through :func:`mirror_caption`.
    """
    return ExtraCaption(tuple(mirror_label(a) for a in caption.actions),
                        tuple(mirror_caption(c) for c in caption.captions))
