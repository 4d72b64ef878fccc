"""The pure AFC model (numpy and scipy only: no Zenoh, no cvxpy): formation geometry
(`formations`), stress checks and metrics (`stress`), the control law (`control`), leader
maneuvers (`maneuver`) and the vectorised reference simulator (`simulator`)."""
