# @package chain.sensors
master_imu: ideal
slave_imu: ideal
imu_rate_hz: 100.0
