# @package filter
# the default: the most honest set-up the matching scheme and the filter allow
# (docs/filter.md, "How honest is each set-up"), chosen per cell by tacmc.mc.study.resolved:
# bias_states=auto: the slave's gyro and accelerometer biases as states, and where the
# scheme has a specific-force row the master's specific-force error too; model=auto: the
# integrated flexure + lever-arm model where the scheme has a velocity or a specific-force
# row, else rigid; rate_h=auto: the rate row in increment form with
# the master's gyro bias as states where the scheme has a rate and a velocity row and no
# attitude row and the filter carries the noise cross-covariance (kf, fmkf, ukf, ssukf),
# else the nominal row; shared_noise=auto: the noise the specific-force row shares with δv, θ
# and θ̇ carried where the scheme has that row and no rate row (vel_sf), else none;
# master_attitude_states=auto: the master INS's own attitude error (and its gyro bias) as
# states where the scheme has an attitude row and the master is a strapdown INS. With
# the paper's vel_rate and the KF: 24 states (= model=integrated_bias_master). The paper's
# own 15-state model is model=rigid.
model: auto
bias_states: auto
rate_h: auto
master_bias_states: auto
master_accel_bias_states: auto
master_attitude_states: auto
shared_noise: auto
