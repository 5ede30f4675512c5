"""Research studies of the paper's claims, apart from the product: the all-attitude study
(:mod:`.attitude`) and the regimes where the QUKF and the EKF differ (:mod:`.regimes`), with
what they share (:mod:`.common`). ``qukf study attitude|regimes`` runs them.
"""
