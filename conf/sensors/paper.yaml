# @package chain.sensors
master_imu: master_navigation
slave_imu: paper_slave
imu_rate_hz: 100.0
