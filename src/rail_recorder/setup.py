from setuptools import find_packages, setup

package_name = 'rail_recorder'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Active suspension team',
    maintainer_email='rail-active-suspension@example.com',
    description='rosbag2-compatible MCAP recorder (ros2 profile, CDR, ros2msg schemas).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = rail_recorder.recorder_node:main',
            'recover = rail_recorder.recover:main',
            'player = rail_recorder.player:main',
        ],
    },
)
