"""Diagnostics of a policy: rerun recordings of episodes (:mod:`.recording`) and matplotlib figures (:mod:`.figures`)."""
