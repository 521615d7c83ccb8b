# @package chain.sensors
master_imu: master_navigation
slave_imu: tactical
imu_rate_hz: 100.0
