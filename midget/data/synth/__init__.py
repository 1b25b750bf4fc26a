"""Procedural paired music and choreography (the built-in training corpus).

music: styles, track plans (tempo, beats, sections) and audio rendering; keys: keyframe
tracks over beats; body: channels to SMPL rotations (leg IK); moves: the movement
primitives; choreo: the composer and dancer styles; corpus: the AIST++-layout writer.
The public entry points are re-exported by `midget.data.synthetic`.
"""
