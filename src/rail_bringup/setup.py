from glob import glob

from setuptools import find_packages, setup

package_name = 'rail_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/params', sorted(glob('params/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='Active suspension team',
    maintainer_email='rail-active-suspension@example.com',
    description='Bringup of the online stack: the launcher that starts the simulator, controller and recorder as separate processes, and their parameter files.',
    license='Apache-2.0',
    entry_points={'console_scripts': ['launcher = rail_bringup.launcher:main',
                                      'lifecycle = rail_bringup.lifecycle:main']},
)
