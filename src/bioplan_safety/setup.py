from glob import glob

from setuptools import find_packages, setup

package_name = 'bioplan_safety'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    package_data={package_name: ['data/*']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='bioplan team',
    maintainer_email='team@bioplan.invalid',
    description='Biomechanical model of the casualty arm (reaction forces, limits, collision), live safety monitor, MCAP recorder and bag analysis.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'safety_monitor = bioplan_safety.monitor.node:main',
            'recorder = bioplan_safety.bags.recorder_node:main',
            'analyze_bag = bioplan_safety.bags.analyze:main',
            'replay_bag = bioplan_safety.bags.replay:main',
            'force_bench = bioplan_safety.bench.force:main',
            'identify_bench = bioplan_safety.bench.identify:main',
            'monitor_bench = bioplan_safety.bench.monitor:main',
        ],
    },
)
