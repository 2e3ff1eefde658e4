"""starsmear.pipeline: the stages of a frame (scene -> render -> extract -> score) and the scoring."""
