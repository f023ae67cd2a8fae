"""The context encoders (`context.encoder`): the paper's, CORRO's contrastive one, FOCAL's
distance-metric one, ground truth."""

from __future__ import annotations

from metadiffuser.context.corro import CorroEncoder
from metadiffuser.context.focal import FocalEncoder
from metadiffuser.context.models import ContextEncoder
from metadiffuser.context.pretrain import CONTRASTIVE, METRIC
from metadiffuser.methods.specs import EncoderSpec

LEARNED = EncoderSpec("learned", ContextEncoder)  # the paper's E, trained with R and P (eq. 1)
CORRO = EncoderSpec("corro", CorroEncoder, objective=CONTRASTIVE)  # Ours+CORRO, and the CORRO agent's
FOCAL = EncoderSpec("focal", FocalEncoder, objective=METRIC)  # the FOCAL agent's (and Ours+FOCAL)
# Ours+GT: z = the task's true parameters; an (unused) E is still built so checkpoints keep their layout
GROUND_TRUTH = EncoderSpec("gt", ContextEncoder, ground_truth=True)
