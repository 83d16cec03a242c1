"""VDA 5050 (version 2.1) over MQTT: attnplan as master control of AGVs.

messages.py  the message models from the spec's tables, validated on send and on receipt
master.py    the master control (sans-IO): orders released up to the next decision, states -> controller
agv.py       a simulated VDA 5050 AGV (sans-IO): drives the released base, reports its state
mqtt.py      the MQTT drivers (aiomqtt) and the embedded broker (amqtt): logins, ACL, retained and
             size rules, fault injection
security.py  Mosquitto password and ACL files, the built-in ACL keyed on usernames
"""
