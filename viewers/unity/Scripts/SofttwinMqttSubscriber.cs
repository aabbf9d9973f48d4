// DTStacks-style subscriber base: one MQTT connection, one topic. The M2Mqtt thread only stores the
// newest raw payload (latest wins: a frame that got two messages applies the second); Unity's main
// loop decodes and parses it in Update. Unlike DTStacks it reconnects with a back-off and never lets
// a bad payload stop the subscriber. M2Mqtt as DTStacks bundles it: MQTT 3.1.1, plain TCP, user
// name and password (its TLS code is not compiled in on the HoloLens build).
using System;
using System.Text;
using System.Threading;
using UnityEngine;
using uPLibrary.Networking.M2Mqtt;
using uPLibrary.Networking.M2Mqtt.Messages;

namespace Softtwin.Headset
{
    public abstract class SofttwinMqttSubscriber : MonoBehaviour
    {
        [Header("Broker (mosquitto on the LAN, viewers/unity/README.md)")]
        public string brokerHost = "192.168.1.10";
        public int brokerPort = 1883;
        public string username = "headset";
        [Tooltip("Stored in the scene: use a headset-only account with read access to softtwin/# only")]
        public string password = "";

        [Header("Topic")]
        [Tooltip("Robot id (1-64 of a-z 0-9 _ -), the <robot> of softtwin/<robot>/...")]
        public string robot = "f1";

        [Tooltip("Seconds between reconnection attempts (doubles up to 30 s)")]
        public float reconnectSeconds = 1f;

        public bool Connected { get { return client != null && client.IsConnected; } }
        public int Received { get; private set; }
        public int Rejected { get; private set; }
        public string LastProblem { get; private set; }

        /// The topic under softtwin/<robot>/, e.g. "armature".
        protected abstract string Leaf { get; }
        /// QoS of the subscription (the broker delivers the lower of publisher's and this).
        protected virtual byte Qos { get { return MqttMsgBase.QOS_LEVEL_AT_MOST_ONCE; } }
        /// Parse and hand on one payload (main thread); return null if used, else why not.
        protected abstract string Consume(string json);

        volatile MqttClient client; // set by the connector thread, read by Update
        readonly object slotLock = new object();
        byte[] latest;
        Thread connector;
        volatile bool stopping;
        float nextAttempt;
        float backoff;

        protected string Topic { get { return "softtwin/" + robot + "/" + Leaf; } }

        protected virtual void OnEnable()
        {
            stopping = false;
            backoff = Mathf.Max(0.1f, reconnectSeconds);
            nextAttempt = 0f;
        }

        protected virtual void Update()
        {
            if (Connected) backoff = Mathf.Max(0.1f, reconnectSeconds);
            else if ((connector == null || !connector.IsAlive) && Time.unscaledTime >= nextAttempt)
            {
                nextAttempt = Time.unscaledTime + backoff;
                backoff = Mathf.Min(backoff * 2f, 30f);
                connector = new Thread(ConnectOnce) { IsBackground = true, Name = "softtwin-mqtt-" + Leaf };
                connector.Start();
            }
            byte[] payload;
            lock (slotLock)
            {
                payload = latest;
                latest = null;
            }
            if (payload == null) return;
            Received++;
            string problem;
            try
            {
                problem = Consume(Encoding.UTF8.GetString(payload));
            }
            catch (Exception e) // JsonUtility throws ArgumentException on text that is not JSON
            {
                problem = e.Message;
            }
            if (problem != null)
            {
                Rejected++;
                LastProblem = problem;
                if (Rejected == 1 || Rejected % 100 == 0)
                    Debug.LogWarning("softtwin " + Topic + ": payload rejected (" + Rejected + "): " + problem);
            }
        }

        void ConnectOnce()
        {
            try
            {
                var c = new MqttClient(brokerHost, brokerPort, false, null, null, MqttSslProtocols.None);
                c.MqttMsgPublishReceived += OnPublish;
                string id = "softtwin-" + Leaf + "-" + Guid.NewGuid().ToString("N").Substring(0, 8);
                byte code = c.Connect(id, string.IsNullOrEmpty(username) ? null : username,
                                      string.IsNullOrEmpty(password) ? null : password, true, 60);
                if (code != MqttMsgConnack.CONN_ACCEPTED || stopping)
                {
                    if (c.IsConnected) c.Disconnect();
                    Debug.LogWarning("softtwin " + Topic + ": broker refused the connection (code " + code + ")");
                    return;
                }
                c.Subscribe(new[] { Topic }, new[] { Qos });
                client = c;
                Debug.Log("softtwin: subscribed to " + Topic + " on " + brokerHost + ":" + brokerPort);
            }
            catch (Exception e)
            {
                Debug.LogWarning("softtwin " + Topic + ": cannot reach " + brokerHost + ":" + brokerPort + ": " + e.Message);
            }
        }

        void OnPublish(object sender, MqttMsgPublishEventArgs e)
        {
            if (e.Topic != Topic) return;
            lock (slotLock) latest = e.Message;
        }

        protected virtual void OnDisable()
        {
            stopping = true;
            var c = client;
            client = null;
            if (c != null && c.IsConnected)
            {
                try { c.Disconnect(); } catch (Exception) { }
            }
        }
    }
}
