"""Physical effects, one file each: how an effect acts when frames are made (render side) and
how the estimator's model accounts for it (model side). See effects/base.py."""
