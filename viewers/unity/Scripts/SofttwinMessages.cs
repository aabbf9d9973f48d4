// The headset wire format (viewers/PROTOCOL.md) as classes for Unity's JsonUtility.
// Field names and nesting follow the gateway's JSON exactly (tests/headset/test_headset_csharp.py
// checks them against the real encoder): JsonUtility ignores unknown keys and leaves missing ones at
// their previous value, so a misspelt field would fail silently. No UnityEngine here: the file
// compiles with plain C# (mcs) too.
using System;

namespace Softtwin.Headset
{
    [Serializable]
    public class TimeMsg
    {
        public long secs;
        public long nsecs;
    }

    [Serializable]
    public class HeaderMsg
    {
        public long seq;
        public TimeMsg stamp;
        public string frame_id;
    }

    [Serializable]
    public class PointMsg
    {
        public float x;
        public float y;
        public float z;
    }

    [Serializable]
    public class QuaternionMsg
    {
        public float x;
        public float y;
        public float z;
        public float w;
    }

    [Serializable]
    public class PoseMsg
    {
        public PointMsg position;
        public QuaternionMsg orientation;
    }

    /// softtwin/<robot>/armature: one LOCAL pose per bone (relative to its parent bone, the root
    /// relative to the robot base), Unity coordinates, metres.
    [Serializable]
    public class ArmatureMsg
    {
        public HeaderMsg header;
        public string[] name;
        public PoseMsg[] poses;
    }

    /// The box the mesh sweeps over its bending range (glTF frame, metres): where a headset frames the twin.
    [Serializable]
    public class BoxMsg
    {
        public float[] min;
        public float[] max;
    }

    [Serializable]
    public class MeshRefMsg
    {
        public string format;
        public string path;
        public string sha256;
        public int vertices;
        public BoxMsg bend_box_m;
    }

    /// softtwin/<robot>/rig (retained): what a headset that connects late needs to build its twin.
    [Serializable]
    public class RigMsg
    {
        public string robot;
        public string profile;
        public string units;
        public string coordinates;
        public string pose_space;
        public string[] name;
        public int[] parent;
        public PoseMsg[] rest;
        public MeshRefMsg mesh;
    }

    /// softtwin/<robot>/status (retained; "offline" is also the gateway's MQTT last-will).
    [Serializable]
    public class StatusMsg
    {
        public string robot;
        public string state;
        public string gateway;
        public long stamp_ns;
    }
}
