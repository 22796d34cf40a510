"""msgnav-replay: offline, deterministic dataset-replay evaluation of MSGNav (zero-shot VLM navigation).

Data flow, one subpackage per stage, each importing only those above it:
dataset -> perception -> graph -> reasoning -> navigation -> eval -> cli.
"""

__version__ = "0.1.0"
