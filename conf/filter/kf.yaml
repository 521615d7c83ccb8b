# @package filter
# Kalman filter, Joseph-form update (tacmc.kf)
name: kf
