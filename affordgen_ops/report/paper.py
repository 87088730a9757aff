"""The paper's published success rates, to print beside ours and never to be mistaken for them.

Table 1: unseen-mesh success of policies trained on 1000 demonstrations (AffordGen: 100 meshes x 10 demos),
per in-category task. Table 3: AffordGen's cross-category success. Both are the paper's numbers, quoted
(issue 14); nothing here was measured in this repository.
"""

from __future__ import annotations

from typing import Final

#: Table 1, unseen meshes, per method: task -> success rate.
PAPER_TABLE1_UNSEEN: Final[dict[str, dict[str, float]]] = {
    "affordgen": {"teapot-pour": 0.519, "mug-hang": 0.707, "knife-cut": 0.510, "shoe-organize": 0.588},
    "cpgen": {"teapot-pour": 0.169, "mug-hang": 0.502, "knife-cut": 0.424, "shoe-organize": 0.266},
    "demogen": {"teapot-pour": 0.131, "mug-hang": 0.402, "knife-cut": 0.224, "shoe-organize": 0.212},
}
#: Table 3, AffordGen cross-category: task -> success rate.
PAPER_TABLE3: Final[dict[str, float]] = {"mug-pour": 0.550, "handbag-hang": 0.831, "saw-cut": 0.402}
#: How each paper row is labelled in our tables ("paper" in the name, always).
PAPER_LABELS: Final[dict[str, str]] = {
    "affordgen": "AffordGen (paper, 100x10)",
    "cpgen": "CPGen (paper, 1000 demos)",
    "demogen": "DemoGen (paper, 1000 demos)",
}
