# @package filter
# Kalman filter, Joseph-form update (tacmc.filters.kf)
name: kf
options: {}
